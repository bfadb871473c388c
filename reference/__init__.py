"""What a drive is measured against, in simulation and on the car alike: the reference trajectories
(paths with their speed profiles), the paper's metrics (§5.1.3) and its success and work-zone
criteria (§5.2, §5.3). Imports controllers only; vehicle_io, sim and latctl build on it."""
