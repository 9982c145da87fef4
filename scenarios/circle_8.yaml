# Eight agents evenly spaced on a circle, each crossing to the antipodal point.
name: circle-8
description: 8-agent antipodal circle swap (twice the training scale)
seed: 0
episodes: 1
generator:
  name: circle
  num_agents: 8
  params: {radius: 0.4, pref_speed: 1.0}
policy: commgen
shield: true   # the local safety filter on the network's commands (not learned; false: the network alone)
