# Thirty-two learned agents on a random case, four times the training scale, in real time with
# bundled radio: each receiver gets its messages as one sample per bundle instead of one per
# message, which two cores need at this size (docs/RUNTIME.md#bundled-radio-many-agents-on-one-host).
name: random-32
description: 32 learned agents, random case, realtime, bundled radio
seed: 1000   # disjoint from the demonstration cases (collect uses seed 0)
episodes: 1
generator: {name: random, num_agents: 32}
policy: commgen
shield: true   # the local safety filter on the network's commands (not learned; false: the network alone)
runtime:
  mode: realtime
  radio_bundle_ms: 2
