# Breaks: 'state_timeout_s' = 0, below its minimum 0.001 s.
/**/controller:
  ros__parameters:
    state_timeout_s: 0.0
