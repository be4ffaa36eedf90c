# Constraint state of the simulated plant: what no standard message carries.
# Sign convention: sigma(q) >= 0 on the robot's side of the surface, sigma = 0 on it;
# multipliers > 0 means the end effector presses on the surface (docs/law.md §1).
std_msgs/Header header
# index of this message among the constraint_state messages published (0, 1, 2, ...), and the
# joint states (= contact wrenches) published so far including this state's: an observer counts
# what it missed. In realtime this topic carries every observe_every_n-th state (and the last).
uint64 sequence
uint64 states_published

# lambda, the constraint multipliers (N for a surface constraint), one per constraint row
float64[] multipliers
# sigma(q), the position residual of each constraint row (m)
float64[] residual
# A(q) qdot, the velocity residual of each constraint row (m/s)
float64[] velocity_residual
# rotor torque actually applied over the step that ends at this stamp (N*m), rotor order
float64[] applied_torque
# commands refused since start (NaN/Inf, wrong length, implausible)
uint64 refused_commands
# command timeouts: lockstep, no answer within lockstep_timeout_s; realtime, no valid
# command for command_timeout_periods periods (the safe torque is applied until one comes)
uint64 command_timeouts
# realtime: ticks that came late and integrated more than one period, and the periods
# so integrated without a state of their own being published (the wall clock never slows)
uint64 late_ticks
uint64 skipped_states
# true while the plant applies its safe torque (no valid command yet, or refused/timed out)
bool safe_torque_active
# the end effector is on the surface (bilateral: always; unilateral: in contact, not in flight)
bool in_contact
