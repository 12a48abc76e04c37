!!python/object/apply:collections.OrderedDict
- - - algo
    - td3
  - - benchmark
    - true
  - - env
    - HalfCheetah-v5
  - - seed
    - 2
