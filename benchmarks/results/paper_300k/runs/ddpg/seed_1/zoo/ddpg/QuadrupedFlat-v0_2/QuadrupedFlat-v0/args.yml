!!python/object/apply:collections.OrderedDict
- - - algo
    - ddpg
  - - benchmark
    - true
  - - env
    - QuadrupedFlat-v0
  - - seed
    - 1
