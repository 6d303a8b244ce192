/**:
  ros__parameters:
    bag_path: ""                        # bag directory to create (required)
    force: false                        # overwrite an existing bag directory
    metadata_period: 2.0                # rewrite metadata.yaml this often [s]
    status_period: 0.25                 # publish the recording progress (diagnostics) this often [s]
    topics: [""]                        # record only these topics ([''] = every topic of the contract)
    discover: true                      # also record /agv topics that are not in the contract (and, with topics, the listed ones of other types once they appear)
    progress_step: 0.01                 # report on /agv/recorder/progress each time the newest stamp received on every loop topic has moved this far (the lockstep simulator paces itself by it) [s]
    flush_period: 0.5                   # hand a chunk to the file at least this often [s]
    vehicle_params_file: ""             # vehicle parameter YAML with the loop's sample rate ('' = agv_vehicle's ats_agv.yaml)
