!!python/object/apply:collections.OrderedDict
- - - algo
    - cem_td3
  - - benchmark
    - true
  - - env
    - QuadrupedFlat-v0
  - - seed
    - 1
