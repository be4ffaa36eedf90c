# Breaks: 'Lambda_lamda', a parameter the controller does not know (a typo of Lambda_lambda).
/**/controller:
  ros__parameters:
    Lambda_lamda: [10.0]
