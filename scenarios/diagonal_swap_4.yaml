# The paper's real-robot test (Sec. IV-D): four robots swap the diagonal corners of a square,
# meeting in the middle. In the units of the training distribution (a 4 m square, 0.3 m robots,
# 1 m/s); a Thymio arena is this scene scaled down. Explicit agents, to show the `agents` form.
name: diagonal-swap-4
description: four robots swapping diagonal positions (paper Fig. 7)
seed: 0
episodes: 1
policy: commgen
shield: true   # the local safety filter on the network's commands (not learned; false: the network alone)
agents:
  - {start: [2.0, 2.0], goal: [-2.0, -2.0], radius: 0.3, pref_speed: 1.0}
  - {start: [-2.0, 2.0], goal: [2.0, -2.0], radius: 0.3, pref_speed: 1.0}
  - {start: [-2.0, -2.0], goal: [2.0, 2.0], radius: 0.3, pref_speed: 1.0}
  - {start: [2.0, -2.0], goal: [-2.0, 2.0], radius: 0.3, pref_speed: 1.0}
