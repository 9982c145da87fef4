# The privileged SA-CADRL expert on the training distribution (reference for the learned policy).
name: expert-random-4
description: SA-CADRL on 4-agent random cases
seed: 1000   # disjoint from the demonstration cases (collect uses seed 0)
episodes: 100
generator: {name: random, num_agents: 4}
policy: cadrl
