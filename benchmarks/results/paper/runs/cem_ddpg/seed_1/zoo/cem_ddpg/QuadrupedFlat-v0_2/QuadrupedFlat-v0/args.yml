!!python/object/apply:collections.OrderedDict
- - - algo
    - cem_ddpg
  - - benchmark
    - true
  - - env
    - QuadrupedFlat-v0
  - - seed
    - 1
