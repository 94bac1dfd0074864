r"""Base configuration: every field the library reads, with the study's defaults.

Run (the presets and sweeps build on this file):

  python -m experiments.train --config configs/base.py --workdir /tmp/avplan \
      --config.degrade.range_m=40

The config is locked: overriding a key that does not exist, or giving a value of
the wrong type, fails at start-up with the key's name. Nothing here is derived from
another field (derived quantities such as the raster's channel count are computed by
the library from the fields they depend on, so they never go stale).
"""

import math

import ml_collections


def sensor_profile() -> ml_collections.ConfigDict:
  """One sensor profile's error model, the identity (`SensorParams` fields;
  configs/sensors/ holds the named ones, with their sources)."""
  p = ml_collections.ConfigDict()
  p.fov_deg = 360.0  # hard field of view centred on the ego heading
  p.max_range_m = math.inf  # hard range
  p.latency_frames = 0  # tracks lag the truth by this many 10 Hz frames
  # Line-of-sight position error std: range_std_m + per_m d + per_m2 d^2 [m].
  p.range_std_m = 0.0
  p.range_std_per_m = 0.0
  p.range_std_per_m2 = 0.0  # monocular depth error ~ d^2
  # Stereo: adds d^2 disparity_std_px / (baseline_m focal_px); baseline 0 = none.
  p.stereo_baseline_m = 0.0
  p.stereo_focal_px = 0.0
  p.stereo_disparity_std_px = 0.0
  p.lateral_std_m = 0.0  # across-line-of-sight std at d = 0 [m]
  p.bearing_std_deg = 0.0  # angular std: across std grows by d x this
  p.error_correlation = 0.5  # share of error variance constant along a track
  p.heading_std_deg = 0.0  # heading error std + per_m d [deg]
  p.heading_std_deg_per_m = 0.0
  p.size_std_fraction = 0.0  # relative (length, width) error std per track
  # Detection chance: max_prob x sigmoid((half_range - d) / softness).
  p.detect_half_range_m = math.inf  # inf = no fall-off with distance
  p.detect_softness_m = 10.0
  p.detect_max_prob = 1.0
  p.fragment_frames = (
      0  # a track's id switches every this many frames; 0 = never
  )
  p.false_positives_per_frame = 0.0  # spurious tracks born per frame (<= 2)
  p.false_positive_range_m = 50.0  # ... within this distance
  p.false_positive_lifetime_frames = 3  # ... lasting this many frames (<= 10)
  return p


def get_config() -> ml_collections.ConfigDict:
  config = ml_collections.ConfigDict()
  config.seed = 0

  # --- Data: where scenes come from and how samples are cut from them. ---
  config.data = ml_collections.ConfigDict()
  config.data.source = (
      "synthetic"  # "synthetic" (generated on the spot) or "l5"
  )
  # Root of the generated/ingested datasets; train/val sets live below it.
  config.data.root = "/tmp/avplan_data"
  config.data.train_path = (
      ""  # an L5-layout dataset (.zarr or its folder); "" = make one
  )
  config.data.val_path = ""
  config.data.train_hours = (
      0.1  # synthetic: hours of driving (1 h = 144 scenes)
  )
  config.data.val_hours = 0.05
  # Seed of the synthetic worlds (city map and traffic); see data.world_seeds.
  config.data.synthetic_seed = 0
  # The synthetic world generator's version the run's worlds are made by: the
  # code's own (`synthetic/dataset/generate.GENERATOR_VERSION`, 5: track ids
  # churn as in the real L5 scene), the only one it can make. Recorded in rows
  # and part of a run's identity, so rows and runs on older worlds are told
  # apart (config_identity.GENERATOR_FIELD); unused for L5 scenes.
  config.data.synthetic_generator_version = 5
  # "shared": every run seed trains on the world of synthetic_seed and
  # validates on synthetic_seed + 1 (the first edition's rows). "per_run": each
  # run seed trains on its own world, so intervals over seeds include dataset
  # variation, and all validate on one world no training world can be
  # (workflows/provision.world_seed). At "shared" the field is left out of a
  # config's identity (config_identity.NEUTRAL_FIELDS).
  config.data.world_seeds = "shared"
  config.data.history_frames = 10  # H: history kept in each sample
  config.data.future_frames = 12  # T: 1.2 s at 10 Hz
  config.data.max_agents = 64  # N: nearest agents kept per sample
  config.data.max_scene_agents = 512  # A: tracks kept per scene record
  # F: frames per scene record (248 = 25 s); longer scenes are truncated, counted.
  config.data.max_scene_frames = 248
  config.data.max_lanes = 96  # M: lane chunks kept per sample
  config.data.max_scene_lanes = 768  # L: lane chunks kept per scene record
  config.data.lane_points = 16  # P: points per lane chunk
  config.data.max_crosswalks = 16  # C: crosswalks per sample / scene record
  config.data.crosswalk_points = 8  # Q
  config.data.label_threshold = 0.5  # keep agents with P(CAR..ANIMAL) > this
  config.data.frame_stride = 1  # use every k-th frame as a training sample
  # Drop frames with fewer than T future frames from the sample records (the loss
  # and ADE are masked by ego_future_valid, so by default every frame is kept).
  config.data.skip_incomplete_future = False
  # Host input pipeline: "grain" (data/loader.py: worker processes, resumes
  # from the data position saved with the checkpoint), the only value. The
  # field stays because it is part of a run's identity: the first edition's
  # rows were made with the hand-written "builtin" loader (another shuffled
  # order; removed after a4a8a3e, now a clear error). At "builtin" and 0
  # workers these two fields are left out of a config's identity
  # (config_identity.NEUTRAL_FIELDS), so those rows' identity still reads.
  config.data.loader = "grain"
  config.data.loader_workers = 0  # grain: reader processes (0 = threads here)

  # --- Perception degradation of the training data (AV-grade = identity). ---
  config.degrade = ml_collections.ConfigDict()
  config.degrade.range_m = math.inf  # remove track portions farther than this
  config.degrade.fov_deg = 360.0  # field of view centred on the ego heading
  config.degrade.iou = 1.0  # positional noise: target IoU with the true box
  config.degrade.rotation_noise_deg = 0.0  # r in r * N(0, 1), per track
  # Keys per-track noise with (seed, scene, track id). -1 = derived from
  # config.seed (train.inputs.degrade_seed), so each run seed draws its own
  # noise; >= 0 pins the draws whatever config.seed is.
  config.degrade.seed = -1
  # Commodity sensors (pipeline/sensors/sensor_models.py), applied after the
  # cuts above: a fleet of up to 3 sensor profiles, each training scene
  # recorded by one of them in the given shares
  # (pipeline/sensors/fleet_mix.py). No profile (the default) = no sensor
  # model. Fill it from the named profiles of configs/sensors/
  # (`sensors.mix_overrides({"av_lidar_suite": 0.1, "dashcam": 0.9})`).
  config.degrade.fleet = ml_collections.ConfigDict()
  config.degrade.fleet.names = ()  # profile names (configs/sensors), in order
  config.degrade.fleet.proportions = ()  # share of scenes of each profile
  for k in range(3):
    config.degrade.fleet[f"profile_{k}"] = sensor_profile()

  # --- Ackermann trajectory perturbation (training only). ---
  config.perturb = ml_collections.ConfigDict()
  config.perturb.probability = 0.5
  config.perturb.lateral_std_m = 0.5  # l5kit planning defaults
  config.perturb.longitudinal_std_m = 1.5
  config.perturb.yaw_std_rad = math.pi / 6
  config.perturb.clip_std = (
      2.0  # offsets clipped to +-clip_std standard deviations
  )
  config.perturb.max_curvature = 0.3  # [1/m]
  config.perturb.max_curvature_rate = 0.3  # [1/m per m travelled]
  config.perturb.max_acceleration = 3.0  # [m/s^2]
  # [m/s^2] on |v^2 kappa|: between comfort (~2) and a car's grip (~8) on dry road.
  config.perturb.max_lateral_acceleration = 4.0
  config.perturb.max_jerk = (
      5.0  # [m/s^3] on |da/dt|; comfort ~2, hard manoeuvres ~10
  )
  config.perturb.min_speed = 0.5  # [m/s] below this no lateral/yaw offset
  # Rejoin fit (`ackermann.SOLVERS`). "lm_reduced" minimises the rejoin cost
  # over smooth control profiles (6 parameters, 6 iterations): ~15x faster
  # than "lm_autodiff", which made the first edition's rows (a config without
  # this field ran it); its targets differ from those on hard offsets, within
  # the same fidelity checks (benchmarks/bench_perturb_kinematics.py).
  # "lm_fast" is "lm_autodiff" with a hand-written Jacobian (cm apart).
  config.perturb.solver = "lm_reduced"

  # --- Bird's-eye-view raster (l5kit geometry). ---
  config.raster = ml_collections.ConfigDict()
  config.raster.size = (224, 224)  # (W, H) pixels
  config.raster.pixel_size = 0.5  # metres per pixel
  config.raster.ego_center = (0.25, 0.5)  # (cx, cy) as fractions of (W, H)
  config.raster.history_frames = 0  # agent/ego box channels for frames t-k..t
  config.raster.map_layers = True
  config.raster.dtype = "float32"  # raster output: float32 | bfloat16 | uint8
  # Unused: boxes are drawn on the columns they cross (kept so that earlier
  # runs' configs still read; see pipeline/raster/raster_params).
  config.raster.max_box_extent_m = 20.0
  config.raster.common_box_extent_m = 7.0
  config.raster.max_large_boxes = 8
  # Window sizes of the centre-sampled map (cost grows with them).
  config.raster.max_lane_quad_extent_m = 8.0  # lane quad (2 m x lane) diagonal
  config.raster.max_lane_segment_m = 4.0  # boundary point spacing (2 m chunks)
  config.raster.max_crosswalk_extent_m = 30.0
  config.raster.lane_line_width_px = 1.0
  # Map channels with exact area coverage (anti-aliased, like the boxes) rather
  # than pixel-centre sampling (no map shape vanishes either way; >= 1 px lines).
  # True: ~2.4x slower map-on rasters on CPU (history 0: 2.4 vs 1.0 ms, see
  # docs/performance.md).
  config.raster.map_coverage = False

  # --- Planner model. ---
  config.model = ml_collections.ConfigDict()
  config.model.name = "resnet50"  # resnet18 | resnet34 | resnet50 | resnet_tiny
  config.model.width = 64  # channels of the first stage
  config.model.dtype = "float32"  # compute dtype: float32 | bfloat16
  config.model.trajectory = "positions"  # head output: positions | deltas

  # --- Training. ---
  config.train = ml_collections.ConfigDict()
  config.train.batch_size = 64  # global batch over all devices
  config.train.epochs = 15
  config.train.learning_rate = 1e-3
  config.train.warmup_steps = 100
  config.train.schedule = "warmup_cosine"  # warmup_cosine | warmup_constant
  config.train.weight_decay = 1e-4
  # loss = sum_t ||xy - xy*|| + yaw_weight * |dyaw|; 0 = the study's eq. (1). At 0
  # the heading output is untrained and policies take headings from the path.
  config.train.yaw_weight = 0.0
  config.train.log_every_steps = 50
  config.train.checkpoint_every_steps = 500
  config.train.keep_checkpoints = 3
  # A cap, not a target: a phase runs min(epochs * steps_per_epoch, max_steps)
  # steps when max_steps > 0, else all its epochs (phases.total_steps; the same
  # for fine-tuning). A cap above the epochs' steps changes nothing: raise
  # train.epochs to train longer. The schedule spans the capped count.
  config.train.max_steps = -1
  # On a CPU, each batch is split over this many XLA host devices, one per
  # core (data parallelism as over GPUs; `train/host_devices.py`): 2 uses both
  # cores of the 2-core class, 1.2-1.5x faster than one. The entry points set
  # it before JAX starts. Part of a run's identity (another count trains other
  # last bits); unused on a GPU. The batch size must be a multiple of it.
  config.train.host_devices = 2

  # --- Fine-tuning on a small AV-grade set (the study: 2 epochs, lr / 10). ---
  config.finetune = ml_collections.ConfigDict()
  config.finetune.enabled = False
  config.finetune.epochs = 2
  config.finetune.learning_rate_factor = 0.1
  config.finetune.train_fraction = 0.1  # AV-grade set size / training set size

  # --- Evaluation (always on AV-grade input). ---
  config.eval = ml_collections.ConfigDict()
  config.eval.batch_size = 64
  config.eval.open_loop = True
  # Open loop on every k-th validation frame: frames 0.1 s apart are nearly the
  # same sample, and intervals resample scenes, so k > 1 buys evaluation time
  # at little cost in precision (the report states the ADE half-width).
  config.eval.open_loop_frame_stride = 1
  config.eval.closed_loop = True
  config.eval.closed_loop_scenes = 32  # validation scenes simulated (-1 = all)
  config.eval.closed_loop_batch = 8  # scenes rolled out at once (queue slots)
  config.eval.max_deviation_m = 4.0  # stop when this far from the expert path
  # Expert-path frames the deviation is measured against: -1 = all of the scene
  # (l5kit), w >= 0 = frames within +-w of the current one (falling behind counts).
  config.eval.reference_window_frames = -1
  config.eval.closed_loop_start_frame = (
      0  # the ego starts at its logged pose here
  )
  config.eval.closed_loop_max_steps = -1  # -1 = simulate to the scene's end
  # Closed-loop agents: "log_replay" (the study: agents replay their log),
  # "reactive" (logged paths, progress by IDM for the ego and the agent ahead;
  # evaluation/reactive_agents.py) or "both" (reactive metrics "reactive_*").
  config.eval.closed_loop_agents = "log_replay"
  config.eval.reactive_max_accel_mps2 = 2.0  # IDM a_max, also catching up
  config.eval.reactive_comfortable_brake_mps2 = 3.0  # IDM b
  config.eval.reactive_min_gap_m = 2.0  # IDM s0, the gap kept at standstill
  config.eval.reactive_time_headway_s = 1.0  # IDM T
  config.eval.reactive_lookahead_m = 50.0  # obstacles farther ahead are ignored
  # Red and yellow stop lines of the scene map stop reactive agents that can
  # still stop comfortably (reactive_agents.py; false: lights ignored).
  config.eval.reactive_stop_at_lights = True
  # Pictures to look at first (plots/eval_pictures.py): GIFs of the worst
  # and a few typical closed-loop drives, open-loop predictions on a few
  # frames. What is written, not computed: not part of a run's identity.
  config.eval.pictures = True
  config.eval.influence = False
  config.eval.influence_samples = 256
  config.eval.very_influential = 0.1
  config.eval.slightly_influential = 0.01
  config.eval.influence_distance_bin_m = (
      10.0  # histogram bins 0-10, 10-20, ... m
  )
  config.eval.influence_max_distance_m = 100.0  # the last bin is ">= this"
  config.eval.influence_bearing_bin_deg = 30.0  # bins over [-180, 180) deg
  config.eval.influence_front_half_angle_deg = (
      45.0  # front / side / back sectors
  )
  config.eval.influence_slots_per_call = (
      0  # agents masked per planner call; 0 = all
  )

  config.lock()
  return config
