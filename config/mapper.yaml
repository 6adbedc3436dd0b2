# Parameters of the tgsformer mapper node (every field of tgsformer_ros.params.MapperConfig).
# Generated from the dataclass defaults (python -m tgsformer_ros.params); edit values, keep the keys.
mapper:
  ros__parameters:
    # model preset used when no checkpoint is given (tiny | paper)  (read-only: restart to change)
    preset: tiny
    # model checkpoint folder or .safetensors; empty = the tiny model shipped in the package  (read-only: restart to change)
    checkpoint: ''
    # torch device for the model (cpu, cuda, cuda:1)  (read-only: restart to change)
    device: cpu
    # torch / OpenMP CPU threads of the worker; 0 = OMP_NUM_THREADS, else 1 (fastest beside a busy process, docs/benchmarks.md)  (range [0, 256]; read-only: restart to change)
    threads: 0
    # frame of every output and of the input poses  (read-only: restart to change)
    map_frame: map
    # message type on the pose topic  (read-only: restart to change)
    pose_type: PoseStamped
    # QoS of the input subscriptions: sensor_data (best effort, depth 5) or reliable  (read-only: restart to change)
    sensor_qos: sensor_data
    # colour input: raw (sensor_msgs/Image on image) or compressed (sensor_msgs/CompressedImage JPEG / PNG on image/compressed, as image_transport publishes it)  (read-only: restart to change)
    image_transport: raw
    # depth input: raw (sensor_msgs/Image on depth) or compressedDepth (image_transport's PNG format with its header, on depth/compressedDepth)  (read-only: restart to change)
    depth_transport: raw
    # bounded input queue of images waiting for the worker (oldest dropped)  (range [1, 1000]; read-only: restart to change)
    queue_size: 4
    # which waiting frame the worker maps: newest (the newest ready one; older ones are skipped_superseded, latency never grows with the queue) or all (every frame in arrival order, as tgsformer run)
    frame_policy: newest
    # map at most this many frames per second (0 = as fast as the worker goes); frames in between are skipped_rate  (range [0, 1000])
    max_rate_hz: 0.0
    # map a frame only when the camera moved at least this far since the last mapped frame, or turned keyframe_min_rotation_deg (both 0 = every frame); others are skipped_keyframe  (range [0, 100])
    keyframe_min_translation_m: 0.0
    # see keyframe_min_translation_m (0 = rotation is no criterion)  (range [0, 180])
    keyframe_min_rotation_deg: 0.0
    # drop an image whose stamp is older than the node's clock (sim or wall time) by more than this  (range [0.001, 86400])
    stale_after_s: 2.0
    # drop an image whose stamp is ahead of the node's clock by more than this, after waiting pose_wait_s for the clock (dropped_future)  (range [0, 86400])
    max_future_s: 1.0
    # max distance to a pose (or half the gap between bracketing poses) for a lookup  (range [0.0001, 60])
    pose_tolerance_s: 0.1
    # how long an image waits for its pose / depth / camera_info (or, ahead of it, the clock) before it is dropped  (range [0.001, 60])
    pose_wait_s: 0.5
    # how much pose history is kept  (range [0.1, 3600])
    pose_buffer_s: 10.0
    # max stamp difference between image, depth and camera_info of one frame  (range [0, 10])
    sync_slop_s: 0.02
    # an image stamp this much older than the last processed one resets the map (a looped bag)  (range [0.001, 86400])
    time_jump_back_s: 1.0
    # occupied voxels whose class probability is below this are not published  (range [0, 1])
    min_confidence: 0.0
    # z of the floor in the world frame (metres): a model with geometric input reads heights above it; with estimate_floor, only until the floor is estimated (diagnostics floor_z_m / floor_source)  (range [-1000, 1000]; read-only: restart to change)
    floor_z_m: 0.0
    # estimate the floor's z from the depth frames (the lowest large up-facing surface with nothing below it) and use it instead of floor_z_m once found; false: floor_z_m always  (read-only: restart to change)
    estimate_floor: true
    # global map voxels: splat (memory splatted on a 0.08 m grid) or primitives (one voxel per stored Gaussian)
    output_mode: splat
    # period of ~/map, ~/map_updates and ~/map_markers (latched, built on their own thread); 0 disables (a load / reset still publishes)  (range [0, 3600])
    map_publish_period_s: 2.0
    # publish ~/map_markers (one CUBE_LIST per (block, class), stable ids, changed ones only)
    publish_markers: true
    # cube budget of ~/map_markers: past it every k-th voxel of each block is drawn (logged, diagnostics map_marker_decimation); 0 = no cap  (range [0, 100000000])
    max_marker_voxels: 500000
    # resend every marker this often so late-joining viewers converge (0 = only after load / reset / decimation change)  (range [0, 86400])
    map_markers_full_period_s: 30.0
    # most Gaussians kept in RAM; past it far regions are spilled to disk (or forgotten, spill_mode); 0 = no bound  (range [0, 1000000000]; read-only: restart to change)
    max_primitives: 0
    # most MiB of Gaussians kept in RAM (like max_primitives); 0 = no bound  (range [0, 1e+06]; read-only: restart to change)
    max_memory_mb: 0.0
    # past max_primitives / max_memory_mb: spill (far regions to safetensors shards, paged back on return) or forget them  (read-only: restart to change)
    spill_mode: spill
    # folder of the spilled shards; empty = a temporary folder (a save writes them next to map_path)  (read-only: restart to change)
    spill_dir: ''
    # > 0: forget the map farther than this from the camera (nvblox's map_clearing_radius_m)  (range [0, 100000]; read-only: restart to change)
    map_clearing_radius_m: 0.0
    # publish ~/gaussians (MarkerArray of ellipsoids of the current frame); may be switched at run time
    publish_gaussians: false
    # topic of the DiagnosticArray  (read-only: restart to change)
    diagnostics_topic: /diagnostics
    # period of the diagnostics  (range [0.01, 3600]; read-only: restart to change)
    diagnostics_period_s: 1.0
    # the diagnostics level (OK / WARN / ERROR) is judged over drops and errors of this last window  (range [0.1, 86400])
    diagnostics_window_s: 10.0
    # diagnostics report STALE when no image arrived for this long  (range [0.1, 86400])
    input_timeout_s: 5.0
    # each kind of problem is logged at its first occurrence, then at most once per this period (with the count)  (range [0, 86400])
    log_period_s: 10.0
    # pose gate: a frame whose camera moved faster than this since the last mapped frame (plus max_jump_m) is not mapped (dropped_pose_jump) unless relocalize_frames consecutive frames agree  (range [0.01, 1000])
    max_speed_m_s: 5.0
    # pose gate: distance always allowed between consecutive mapped frames, whatever the time between them  (range [0.001, 10000])
    max_jump_m: 1.0
    # pose gate: this many consecutive jumped frames that agree with each other are accepted as a relocalisation (pose_relocalized, logged)  (range [2, 1000])
    relocalize_frames: 3
    # frames whose share of depth pixels with a return (finite, in the model's depth range) is below this are not mapped (dropped_low_valid_depth); pixels without a return never erase the map  (range [0, 1])
    min_valid_depth_fraction: 0.05
    # an image or depth message larger than this (bytes) is dropped on arrival (dropped_oversize_image / dropped_oversize_depth)  (range [1, 17179869184])
    max_image_bytes: 67108864
    # byte bound of the pending images and, separately, of the buffered depth images (oldest dropped, as with queue_size)  (range [1, 68719476736])
    max_buffer_bytes: 268435456
    # the only folder ~/save_map writes to and load_map_on_start reads from; '' = the folder of a start-up map_path, else $ROS_HOME/tgsformer_maps  (read-only: restart to change)
    map_dir: ''
    # let map_path be any path (absolute, '..'), as before 0.3: only for a trusted DDS domain  (read-only: restart to change)
    allow_any_map_path: false
    # map file name inside map_dir that ~/save_map writes (and load_map_on_start reads); absolute paths and '..' are refused unless allow_any_map_path
    map_path: ''
    # load map_path at start when it exists  (read-only: restart to change)
    load_map_on_start: false
    # write map_path when the node shuts down
    save_map_on_shutdown: false
    # Rerun sink: '' (off), 'save:<file.rrd>', 'spawn' or 'serve' (127.0.0.1)  (read-only: restart to change)
    rerun: ''
    # keep the object layer (connected components of the object classes in the global map) and publish ~/objects (vision_msgs/Detection3DArray, latched) and ~/object_markers on change; ~/find_objects answers from it
    publish_objects: true
    # a map voxel takes part in an object only when its class probability is at least this  (range [0, 1])
    objects_min_voxel_confidence: 0.3
    # an object is reported when it has at least this many 0.08 m voxels  (range [1, 10000000])
    objects_min_voxels: 60
    # an object is reported when the mean class probability of its voxels is at least this (its score)  (range [0, 1])
    objects_min_mean_confidence: 0.4
    # a class-consistent part of a cluster of object voxels (any object class, 26-connected) is an object of its own only with at least this many voxels; smaller parts join the cluster's largest such part (1 = every class-consistent component is an object)  (range [1, 10000000])
    objects_min_part_voxels: 400
    # an object that vanishes (e.g. its voxels dip below objects_min_voxel_confidence) keeps its id this many map updates: a new object overlapping its last voxels takes the id back (0 = every vanished id retires)  (range [0, 10000])
    objects_reid_updates: 10
    # where the camera pose comes from: topic (the pose topic, composed with TF when its frames are not map_frame / the camera) or tf (map_frame <- camera_frame from /tf + /tf_static at the image stamp; no pose topic)  (read-only: restart to change)
    pose_source: topic
    # the camera's optical frame for TF lookups; empty = the image's header.frame_id  (read-only: restart to change)
    camera_frame: ''
    # 'x y z qx qy qz qw': the camera optical frame in the pose topic's child frame (e.g. base_link), used when TF does not have that link; empty = TF only  (read-only: restart to change)
    camera_extrinsic: ''
    # history kept per dynamic TF link  (range [0.1, 3600]; read-only: restart to change)
    tf_cache_s: 10.0
    # auto: depth whose depth/camera_info or frame differs from the colour image's is registered to it (reprojected with TF between the two optical frames, nearest surface per pixel; a missing transform is dropped_depth_no_transform); off: depth is taken as registered (same aspect required, the behaviour before registration); require_aligned: such depth is dropped (dropped_depth_unregistered)
    depth_registration: auto
    # depth without its own depth/camera_info (nothing to register it with) whose frame_id differs from the colour image's is dropped unless TF shows the frames coincide (dropped_depth_unregistered)
    require_registered_depth: true
    # camera matrix from camera_info: P (of the rectified image; K when P is all zeros) or K
    intrinsics_source: P
    # publish ~/projected_map (nav_msgs/OccupancyGrid, latched) and ~/projected_map_updates every map_publish_period_s
    publish_projected_map: true
    # lowest voxel centre (map frame z) that makes a ~/projected_map cell occupied; also the bottom of the band where depth rays mark cells free  (range [-100, 100])
    projection_min_z_m: 0.1
    # highest voxel centre that makes a ~/projected_map cell occupied (top of the band)  (range [-100, 100])
    projection_max_z_m: 2.0
    # comma-separated classes that never make a ~/projected_map cell occupied
    projection_exclude_classes: 'floor,ceiling'
    # cell size of ~/projected_map  (range [0.01, 10]; read-only: restart to change)
    projection_resolution_m: 0.08
