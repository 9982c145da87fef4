# Eight agents on random cases, two of which ignore everyone and drive straight to their goal.
name: random-8-noncoop-2
description: 8 agents (6 cooperative, 2 non-cooperative), random case distribution
seed: 1000   # disjoint from the demonstration cases (collect uses seed 0)
episodes: 100
generator: {name: random, num_agents: 8}
policy: commgen
shield: {messages: senders, silent_horizon_s: 1.5, silent_margin: 0.4}
                              # the local safety filter on the network's commands (not learned; false: the
                              # network alone), also keeping clear of every agent heard, and further (0.4 m,
                              # 1.5 s ahead) from a moving neighbour that sends nothing
ignore_arrived: 0.2           # the network leaves out the messages of arrived agents (the filter still sees them)
policy_overrides: {6: noncooperative, 7: noncooperative}
