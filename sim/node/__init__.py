"""The simulator node's parts, one per seam (``sim.sim_node.SimulatorNode`` wires them):

- ``plant``: the simulated car (sim.vehicle, N = 1) and its sensors (sim.sensors); friction, mass and
  actuator-saturation faults act here;
- ``ecus``: the steering and powertrain ECUs (sim.steering_ecu); driver-override and actuator faults;
- ``can_frontend``: the bus (reception of the commands, the status and sensor frames on their cycle
  times with counters and checksums); the CAN faults;
- ``gnss_output``: the receiver's NMEA on the serial port; the GNSS faults;
- ``progress``: the distance along the path (distance-triggered faults, the end of the run);
- ``truth``: the true state of every tick;
- ``schedule``: the ticks on the node clock's deadlines (late, unpublished, timed).

Which faults are active is decided once, by sim.faults.FaultInjector; each part applies its own.
"""
