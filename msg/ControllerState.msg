# State of the smooth sliding-mode backstepping controller, for a person tuning it.
# Paper notation (docs/law.md): e_p = q2d - q2, lambda_tilde = lambda_d - lambda,
# s = [e_lambda; e_p_dot + Lambda e_p], z1_tilde = z1d - z1, z2_tilde = z2d - z1_dot.
uint8 STATUS_OK = 0
uint8 STATUS_WAITING = 1
uint8 STATUS_REFUSED = 2
uint8 STATUS_STALE = 3
uint8 STATUS_SATURATED = 4
# the supervisor gave up (repeated re-starts): safe command sent, no answer until re-activated
uint8 STATUS_STOPPED = 5

std_msgs/Header header
# index of this message among the ~/state messages published (0, 1, 2, ...), and the commands
# published so far including the one this state goes with: an observer counts what it missed
uint64 sequence
uint64 commands_published
# stamp of the joint state this command answered
builtin_interfaces/Time state_stamp
uint8 status

float64[] q2d
float64[] q2d_dot
float64[] e_p
float64[] e_p_dot
float64[] lambda_d
float64[] lambda_measured
float64[] lambda_tilde
float64[] e_lambda
float64[] s
float64[] z1_tilde
float64[] z2_tilde
# robust gain rho(t) = u + v_rho t (capped)
float64 rho
# composite Lyapunov function V3 (docs/law.md §6 weighting)
float64 v3
# the law's link-mass estimate (kg, link order): the adapted phi_hat with the option adaptation
# (docs/adaptation.md), else empty
float64[] phi_hat
# law output before limits, and the torque actually commanded (N*m), rotor order
float64[] tau_raw
float64[] tau
# wall time spent computing this command (s)
float64 compute_time_s
# states answered with the law since start
uint64 answered_states
uint64 refused_states
uint64 stale_events
uint64 deadline_misses
# re-starts of the law from the measured state (tracking lost, an input gap, a new time base)
uint64 restarts
