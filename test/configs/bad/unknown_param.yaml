# Breaks: 'rate_hertz', a parameter the plant does not know (a typo of rate_hz).
/**/plant:
  ros__parameters:
    rate_hertz: 1000.0
    timing_mode: lockstep
