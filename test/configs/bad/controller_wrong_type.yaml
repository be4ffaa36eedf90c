# Breaks: 'u' is a string, where a number is expected.
/**/controller:
  ros__parameters:
    u: fast
