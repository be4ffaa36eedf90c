# Breaks: 'psi' has 3 entries for the 2 joints of joint_names.
/**/controller:
  ros__parameters:
    joint_names: [shoulder, elbow]
    psi: [20.0, 20.0, 20.0]
