/**:
  ros__parameters:
    bag_path: ""                        # bag directory to create (required)
    force: false                        # overwrite an existing bag directory
    metadata_period: 2.0                # rewrite metadata.yaml this often [s]
    discover: true                      # also record /agv topics that are not in the contract
    flush_period: 0.5                   # hand a chunk to the file at least this often [s]
    sample_rate: 400.0                  # the loop's sample rate (the stamp window's unit) [Hz]
