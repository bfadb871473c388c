"""The car's actuator ECUs in the node: the EPS and the powertrain ECU (sim.steering_ecu) behind the
CAN front end, deciding each tick what the vehicle's actuators get; the driver-override and
actuator faults act here.

The CAN front end (sim.node.can_frontend) hands in every STEER_CMD with a good checksum
(``SteeringEcu.on_frame``) and every accepted command; ``update`` then gives the steering-wheel angle
reference the EPS's PD tracks (inside the vehicle model, §5.1.1), the PD's reference rate, the
acceleration request and what STEER_STATUS / POWERTRAIN_STATUS report.
"""

from __future__ import annotations

from dataclasses import dataclass

from controllers.vehicle_params import VehicleParams
from sim.faults import EcuFaults
from sim.steering_ecu import PowertrainEcu, PowertrainMode, SteeringEcu, SteeringLimits, SteerMode


@dataclass(slots=True)
class EcuOutput:
    """The ECUs' decision of one tick."""

    sw_ref_rad: float
    """Steering-wheel angle the PD tracks (the request while ACTIVE, the held angle otherwise)."""
    sw_ref_rate_radps: float
    """The PD's reference derivative (sim.vehicle)."""
    accel_req_mps2: float
    torque_nm: float
    """The PD's motor torque T_c = K_llp (delta_ref - delta) + K_lld (delta_ref' - delta') (Eq. 6)."""
    steer_mode: SteerMode
    pt_mode: PowertrainMode


class Ecus:
    """The EPS (``eps``) and the powertrain ECU (``pt``) of one car."""

    def __init__(self, params: VehicleParams, command_timeout_s: float, command_period_s: float,
                 ecu_limits: bool = True, verifier=None) -> None:
        """``ecu_limits``: the EPS enforces its own angle/rate limits; ``verifier``: a
        vehicle_io.secoc.SecOcReceiver for authenticated STEER_CMD, or None."""
        self.params = params
        self.eps = SteeringEcu(command_timeout_s, SteeringLimits.for_vehicle(params) if ecu_limits else None,
                               command_period_s=command_period_s, verifier=verifier)
        self.pt = PowertrainEcu(command_timeout_s)

    def update(self, t_s: float, sw_angle_rad: float, sw_rate_radps: float, v_mps: float) -> EcuOutput:
        """The decision at ``t_s`` from the wheel's true angle and rate and the car's speed."""
        eps, p = self.eps, self.params
        sw_ref = eps.update(t_s, sw_angle_rad)
        sw_ref_rate = eps.reference_rate(t_s)
        a_req = self.pt.update(t_s, v_mps)
        torque = p.pd_kp_nm_per_rad * (sw_ref - sw_angle_rad) + p.pd_kd_nms_per_rad * (sw_ref_rate - sw_rate_radps)
        return EcuOutput(sw_ref, sw_ref_rate, a_req, torque, eps.mode, self.pt.mode)

    def apply_faults(self, faults: EcuFaults, t_s: float) -> None:
        """Driver-override edges and actuator faults (sim.faults.FaultInjector.ecu_faults) at ``t_s``."""
        for edge in faults.overrides:
            if edge.start:
                self.eps.trigger_driver_override(edge.duration_s, t_s)
            else:
                self.eps.end_driver_override(t_s)
        if self.eps.fault != faults.steering:
            self.eps.inject_fault(faults.steering)
        if self.pt.fault != faults.powertrain:
            self.pt.inject_fault(faults.powertrain)
