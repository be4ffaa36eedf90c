# Breaks: the file itself (a YAML syntax error: the list of link_lengths is never closed).
/**/plant:
  ros__parameters:
    rate_hz: 1000.0
    link_lengths: [1.0, 1.0
    timing_mode: lockstep
