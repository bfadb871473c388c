# Names vulture reports as unused that are used where it cannot see (`make lint` passes this file
# to vulture; it is never imported). Each entry says why. Dead code is removed instead of listed here.

# Dataclass fields that leave through dataclasses.asdict (JSON output, CSV, tables), not attribute reads.
s_preview_m  # controllers.geometry.TrackingErrors: filled positionally, part of the projection result
stopped_early  # latctl.soak.SoakResult -> `latctl soak --json` (tests/latctl/test_cli_logs.py reads the key)
_.stopped_early
p50_us  # sim.perf.StepTiming -> `latctl perf` (latctl/commands/perf.py reads the dict keys)
p99_us
max_us
mean_us
cpu_p50_us
cpu_p99_us
goal_p99_us
meets_goal
mpc_iterations_p50
mpc_iterations_p99
mpc_fallback_rate
_.mpc_iterations_p50
_.mpc_iterations_p99
_.mpc_fallback_rate
up_m  # controllers.plant_params.GnssLeverArm: the antenna's height, a vehicle TOML key (no roll/pitch to move it)
median_period_s  # vehicle_io.mcap_read.ChannelStats -> `latctl log info --json`
std_minor_m  # vehicle_io.nmea.GnssAccuracy: a field of the parsed GST sentence (its full record)
rejected_heading  # vehicle_io.localization.LocalizationStats: counters for a reader of the stats
rejected_stale
_.rejected_heading
_.rejected_stale

# Fields of numba records (vehicle_io.localization_kernels.STATE_DTYPE) written by the kernels as
# attributes and read back by name (st["latch_a"], "reinit_" + why in Localization.stats_of).
_.stuck_utc_s
_.stuck_held_s
_.latch_a
_.latch_b
_.latch_c
_.reinit_time_back
_.reinit_inconsistent
_.reinit_outage
_.reinit_rejections

# Dataclass fields read by position (VehicleState.as_array -> sim.vehicle_kernels.step_batch rows) or
# offered to every controller (controllers.interface.Observation: the estimated lateral speed, which
# no shipped controller uses yet).
_.v_y_mps

# Enum members and documented vocabularies.
PPS  # vehicle_io.nmea.FixQuality: a GGA fix-quality value a receiver may send (3)
REASONS  # vehicle_io.can_codec / vehicle_io.secoc: the reasons' vocabulary the docstrings refer to

# Hooks a framework calls.
_._do  # pymoo Repair._do / Sampling._do (sim.tuning)
_.n_offsprings  # pymoo's NSGA2 attribute, read by the algorithm (sim.tuning's last, smaller generation)
_._recv_internal  # python-can BusABC hook (vehicle_io.can_bus)
_.on_error  # python-can Listener hook (vehicle_io.mcap_log.CanLogListener)
pytest_runtest_setup  # pytest hook (tests/conftest.py)
pytest_collection_modifyitems  # pytest hook (tests/conftest.py)
pytestmark  # pytest module marker (tests/vehicle_io/test_can_socketcan.py)
_heap_frozen_for_module_drives  # autouse pytest fixture (tests/conftest.py): pytest sets it up, no test names it
_heap_frozen_for_test_drives  # likewise

# Public API for programs that embed the package (documented in docs/mcap_log.md).
install_signal_handlers  # vehicle_io.mcap_log

# Callbacks of foxglove-sdk's ServerListener protocol (vehicle_io.foxglove_live._Listener): the SDK's
# server calls them by name from its own threads.
_.on_subscribe
_.on_unsubscribe
_.on_client_advertise
_.on_client_unadvertise
_.on_message_data
_.exc_text  # logging.LogRecord: read by the parent's Formatter (sim/node_process.py)

# tools/bench_loop.py: the interpreter reads it (sys.settrace delivers one "opcode" event per instruction).
_.f_trace_opcodes
