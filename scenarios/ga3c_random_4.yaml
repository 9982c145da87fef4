# The privileged GA3C-CADRL expert (pretrained weights of gym-collision-avoidance, run in numpy).
name: ga3c-random-4
description: GA3C-CADRL on 4-agent random cases
seed: 1000   # disjoint from the demonstration cases (collect uses seed 0)
episodes: 100
generator: {name: random, num_agents: 4}
policy: ga3c
