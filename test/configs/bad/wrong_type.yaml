# Breaks: 'substeps' is a string, where an integer is expected.
/**/plant:
  ros__parameters:
    substeps: four
    timing_mode: lockstep
