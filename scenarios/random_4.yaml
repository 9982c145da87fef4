# Four agents on random cases of the reference distribution (the training scale).
name: random-4
description: 4 agents, random case distribution of gym-collision-avoidance (train scale)
seed: 1000   # disjoint from the demonstration cases (collect uses seed 0)
episodes: 100
generator: {name: random, num_agents: 4}
policy: commgen
shield: false  # the network alone: what network-fault experiments measure (true: behind the local safety filter)
checkpoint: checkpoints/commgen-default
