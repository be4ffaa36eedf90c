# Breaks: 'link_masses' has 3 entries for the 2 joints of joint_names.
/**/plant:
  ros__parameters:
    joint_names: [shoulder, elbow]
    link_masses: [1.0, 1.0, 1.0]
    timing_mode: lockstep
