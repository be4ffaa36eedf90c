# Breaks: 'rho_max' = 50 is below u = 80 (each value is in range; together they are not).
/**/controller:
  ros__parameters:
    u: 80.0
    rho_max: 50.0
