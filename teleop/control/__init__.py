"""The paper's controller, as pure functions over explicit state.

- :mod:`teleop.control.history`: the held (zero-order-hold) input signal U(t) shared by the
  predictor and the replay;
- :mod:`teleop.control.integrate`: RK4 integration of f0 (3) under a held input;
- :mod:`teleop.control.feedback_linearization`: κ, eq. (92);
- :mod:`teleop.control.predictor`: p̂(1, t) = Z(t + D̂), eq. (18);
- :mod:`teleop.control.estimator`: the replay (21)-(22), its sensitivity (26)-(32) and the
  update law (33)-(34);
- :mod:`teleop.control.controller`: the operator-side controller that ties them together;
- :mod:`teleop.control.interface`: what any controller the operator loop runs must provide,
  and the loader of a user's class (``--controller MODULE:CLASS``).
"""
