# Constraint state of the simulated plant: what no standard message carries.
# Sign convention: sigma(q) >= 0 on the robot's side of the surface, sigma = 0 on it;
# multipliers > 0 means the end effector presses on the surface (control_law.md §1).
std_msgs/Header header

# lambda, the constraint multipliers (N for a surface constraint), one per constraint row
float64[] multipliers
# sigma(q), the position residual of each constraint row (m)
float64[] residual
# A(q) qdot, the velocity residual of each constraint row (m/s)
float64[] velocity_residual
# rotor torque actually applied over the step that ends at this stamp (N*m), rotor order
float64[] applied_torque
# commands refused since start (NaN/Inf, wrong length), and lockstep timeouts
uint64 refused_commands
uint64 command_timeouts
# true while the plant applies its safe torque (no valid command yet, or refused/timed out)
bool safe_torque_active
