# Parameters of the tgsformer mapper node (every field of tgsformer_ros.params.MapperConfig).
# Generated from the dataclass defaults; edit values, keep the keys.
mapper:
  ros__parameters:
    # model preset used when no checkpoint is given (tiny | paper)  (read-only: restart to change)
    preset: tiny
    # model checkpoint folder or .safetensors; empty = the tiny model shipped in the package  (read-only: restart to change)
    checkpoint: ''
    # torch device for the model (cpu, cuda, cuda:1)  (read-only: restart to change)
    device: cpu
    # torch / OpenMP CPU threads of the worker; 0 = OMP_NUM_THREADS, else 1 (fastest beside a busy process, README Benchmarks)  (read-only: restart to change)
    threads: 0
    # frame of every output and of the input poses  (read-only: restart to change)
    map_frame: map
    # message type on the pose topic  (read-only: restart to change)
    pose_type: PoseStamped
    # QoS of the input subscriptions: sensor_data (best effort, depth 5) or reliable  (read-only: restart to change)
    sensor_qos: sensor_data
    # bounded input queue of images waiting for the worker (oldest dropped)  (read-only: restart to change)
    queue_size: 4
    # process at most this many frames per second (0 = as fast as the worker goes); extra frames are dropped
    max_rate_hz: 0.0
    # drop an image when it is older than the newest image by more than this
    stale_after_s: 2.0
    # max distance to a pose (or half the gap between bracketing poses) for a lookup
    pose_tolerance_s: 0.1
    # how long an image waits for its pose / depth / camera_info before it is dropped
    pose_wait_s: 0.5
    # how much pose history is kept
    pose_buffer_s: 10.0
    # max stamp difference between image, depth and camera_info of one frame
    sync_slop_s: 0.02
    # an image stamp this much older than the last processed one resets the map (a looped bag)
    time_jump_back_s: 1.0
    # occupied voxels whose class probability is below this are not published
    min_confidence: 0.0
    # global map voxels: splat (memory splatted on a 0.08 m grid) or primitives (one voxel per stored Gaussian)
    output_mode: splat
    # period of ~/map and ~/map_markers (latched); 0 disables
    map_publish_period_s: 2.0
    # publish ~/map_markers (MarkerArray of per-class CUBE_LISTs)
    publish_markers: true
    # publish ~/gaussians (MarkerArray of ellipsoids of the current frame)
    publish_gaussians: false
    # topic of the DiagnosticArray  (read-only: restart to change)
    diagnostics_topic: /diagnostics
    # period of the diagnostics  (read-only: restart to change)
    diagnostics_period_s: 1.0
    # file the ~/save_map service writes (and load_map_on_start reads)
    map_path: ''
    # load map_path at start when it exists  (read-only: restart to change)
    load_map_on_start: false
    # write map_path when the node shuts down
    save_map_on_shutdown: false
    # Rerun sink: '' (off), 'save:<file.rrd>', 'spawn' or 'serve' (127.0.0.1)  (read-only: restart to change)
    rerun: ''
