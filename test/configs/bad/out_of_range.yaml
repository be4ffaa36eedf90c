# Breaks: 'rate_hz' = 0, below its minimum 1 Hz.
/**/plant:
  ros__parameters:
    rate_hz: 0
    timing_mode: lockstep
