# Recorder node: the topics it records into a rosbag2 bag, storage, flushing, splits.
# Generated from the parameter declarations by `make config`; edit a copy, not this file.
# Load with `--ros-args --params-file` or `sim --set`; SI units (REP-103).
/**/recorder:
  ros__parameters:
    output: ''  # bag folder to create; empty: deva_YYYYmmdd-HHMMSS here
    overwrite: false  # replace an existing bag of that name
    namespaces: ''  # comma-separated namespaces to record; empty: the node's own (/deva)
    topics: ''  # comma-separated topics (relative: in each namespace); empty: every contract topic of each namespace
    diagnostics: true  # also record /diagnostics
    storage: mcap  # storage format; one of mcap, sqlite3
    compression: none  # zstd: compressed MCAP chunks / sqlite3 messages; one of none, zstd
    flush_period: 0.25  # write everything received to disk this often: at most this much (plus the queue) is lost if the recorder is killed [s]; >= 0.01, <= 1
    split_size_mib: 0.0  # start a new file at this size; 0: never [MiB]; >= 0
    split_duration: 0.0  # start a new file after this span; 0: never [s]; >= 0
    queue_size: 200000  # messages buffered between the subscriptions and the writer thread; when full, new messages are dropped and counted; >= 100
    discovery_period: 0.2  # how often the graph is searched for publishers: of the topics not subscribed at start-up, and of contract topics with a QoS the contract cannot match [s]; >= 0.01, <= 10
    max_message_bytes: 8388608  # larger messages are not recorded (counted per topic as refused), so a flood of huge messages cannot fill the disk or stall the other topics [B]; >= 1024, <= 2.14748e+09
    queue_bytes: 536870912  # bytes buffered between the subscriptions and the writer thread; when full, new messages are dropped and counted [B]; >= 1.04858e+06, <= 2.14748e+09
    acknowledge: false  # publish reader_ack: ready once the loop's topics of the node's namespace have publishers matched, then the last period whose plant_state and controller_state were received (the plant's acknowledging_readers waits for it; bringup: on)
    realtime_priority: 5  # always (bringup: 5 below the loop's in real time, 0 in lockstep): SCHED_FIFO priority of the node's executor thread, its middleware threads one below (1-99; needs CAP_SYS_NICE or an rtprio limit, else a warning and normal scheduling); 0: normal scheduling; >= 0, <= 99
