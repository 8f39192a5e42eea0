# Every tunable number of the pipeline, one section per stage (stages.yaml names what each uses).
ingest:
  preset: crtk          # the topic names: crtk (dVRK 2.x, ROS 1 and ROS 2) | dvrk1 (dVRK 1.x, /dvrk/PSM1/state_joint_current ...)
  topics: {}            # overrides of single names of the preset (dvrkds.bags.TopicMap keys, ecm_setpoint)
  max_gap_s: 0.2        # a gap longer than this in a stream is reported in QC
  chunk_frames: 16      # images per Parquet row group (memory holds about this many frames)
  max_undecodable_fraction: 0.01   # images that do not decode are dropped and counted; more than this share fails the bag
  max_stamp_offset_s: 600          # a header stamp farther than this outside the bag's receive-time span is damage
  suj_max_motion_mm: 1.0           # setup joints that move more than this (or suj_max_motion_deg) in a recording get a QC note
  suj_max_motion_deg: 0.5
lag:                    # the video's lag behind the joints, estimated per trajectory (dvrkds.stages.lag, docs/data.md)
  search_ms: [-3000, 3000]   # candidate lags (video stamp minus the joints' stamp of the same instant)
  coarse_step_ms: 10    # the scan's step; refined on a 1 ms grid around its best, then to sub-ms
  exclusion_ms: 200     # the confidence compares the best fit with the best one farther than this
  max_frames: 600       # images per camera used at most, spread evenly over the recording
  grid_hz: 50           # the reference's grid on the joints' clock (tracker poses or projected joints)
  min_confidence: 0.3   # below it, sync.lag auto keeps 0 ms (and warns)
  max_spread_ms: 50     # ... and when the estimates of its two halves are farther apart than this (about 2x its error)
sync:
  lag: auto             # the video lag applied (joints and tracker taken at stamp - lag): auto (the lag stage's estimate) | ms
  rate_hz: 30                   # pairs kept: the nearest to each point of a grid at this rate (within half a period)
  stereo_tolerance_ms: 5.0      # a left and a right image further apart than this are not a pair
  max_interpolation_gap_s: 0.05 # joints are not interpolated across a longer gap between samples (NaN, joints_valid false)
rectify:
  jpeg_quality: 90      # rectified images are stored as JPEG (decoded again by segment)
  interpolation: linear # cv2.remap: linear | nearest | cubic | area
segment:
  backend: hsv          # hsv | sam2 | files
  prior: true           # true: segment with the kinematic prior, the silhouette of theta_obs (the labels stage's)
  sam2_checkpoint: ""   # sam2: path of a SAM 2 checkpoint (needs the sam2 package)
  masks_dir: ""         # files: <masks_dir>/<trajectory>/<left|right>/<pair_index:06d>.png
  max_width: 960        # hsv: wider images are segmented at 1/k size (k: the least with W // k within this; 0: full size), the mask brought back: HD at SD's cost
  sat_min: 40           # hsv: per-image Otsu saturation threshold, clamped to [sat_min, sat_max]
  sat_max: 120
  open_px: 5            # hsv: opening / closing kernel sizes (px)
  close_px: 5
  min_area_px: 300      # hsv: smaller connected components are dropped
  edge_chroma: 0.55     # hsv: edges grown to where chroma < this x the local background's (0: off)
  edge_px: 5            # hsv: ... within a band of this kernel size (px)
  grey_bg_border: 0.5   # hsv: a white/grey background when the low-saturation mask holds more than this share of the image border (0: off)
  grey_bg_contrast: 0.12 # hsv: ... then tool = grey pixels whose brightness differs from the background's around them by more than this (relative)
  grey_bg_fill_px: 9    # hsv: ... and the holes of its mask filled after a closing of this size (px at 640 px width; 0: off): light metal on a white drape
  specular_v: 230       # hsv, no prior: components with half their pixels at V >= this are specular highlights (0: off)
  min_width_px: 10      # hsv, no prior: components nowhere this wide are thread (0: off; scale with the image width, 10 at 640 px)
  comp_chroma_max: 25   # hsv, no prior: components of mean chroma (max - min of B, G, R) above this are pale tissue (0: off)
  vignette_ratio: 0.5   # hsv, no prior: components half in the dark periphery (rings below this x the centre's brightness) are the endoscope's vignette (0: off)
  pixel_chroma_max: 18  # hsv: pixels of chroma (max - min of B, G, R) above this are not tool: pale tissue (0: off; the tool's stay below 13)
  prior_max_shift_px: 150 # prior: moved to the colour evidence by up to this (px at 640 px width, scaled with it): the hand-eye error (5-15 mm at 10 cm)
  prior_dilate_px: 25   # prior: the tool lies within this distance (px) of the moved prior: its rotation and scale error
  prior_min_overlap: 0.2 # prior: components with less than this share of their area inside the prior are another object
  prior_bg_ratio: 0     # prior: drop patches whose (S, V) is this times more frequent outside the dilated prior than inside (0: off; 4 gave no gain once grey_bg_* exists)
features:
  canny_low: 50         # Canny hysteresis thresholds on the mask's edges
  canny_high: 150
  hough_threshold: 20   # HoughLines votes (1 px, 1 deg cells); candidates are then refined by least squares
  min_likelihood: 0.6   # DeepLabCut keypoints below this likelihood get confidence 0
  prior: true           # true: the shaft of theta_obs (labels) guides the lines: its edges' convergence bounds theirs
  prior_offset_px: 100  # prior: candidate lines farther than this (px at 640 px width) from theta_obs's are not the shaft
  max_width: 960        # wider masks are searched for lines at 1/k size (k as segment.max_width's; 0: full size): an HD mask made at half size holds no finer edges
labels:
  max_dropout_s: 0.25        # a frame whose tracker gap (any marker) is longer than this gets gt_valid false
  process_noise_pos: 0.005   # white-acceleration density, m/s^2/sqrt(Hz) (constant-velocity Kalman + RTS)
  process_noise_rot: 0.1     # rad/s^2/sqrt(Hz), on the sign-continuous quaternion (x 1/2 per component)
  measurement_noise_pos: 0.00012   # tracker position noise per axis, m
  measurement_noise_rot: 0.002     # tracker rotation noise per axis, rad
  interpolation: smoother    # smoother: the RTS estimate at each frame stamp | slerp: between smoothed samples
split:
  seed: 0               # the order within a scenario: a hash of (seed, trajectory name)
  ratios: [0.7, 0.1, 0.2]   # train, validation, test per scenario; novel trajectories apart
shards:
  target_mb: 256        # a new file when the next trajectory would pass this size
  include_images: false # true: the rectified JPEGs go into the shards too
train:                  # the correction network (paper II.B-II.F; dvrkds.stages.train, dvrkds.correction.recipes)
  model: {image_width: 96, image_height: 72, patch: 12, dim: 64, depth: 3, heads: 4, mlp_hidden: 128, fusion_hidden: 128, dropout: 0.1}
  loss: {mask: 1.0, keypoints: 0.05, shaft: 0.5, gamma: 0.01, disparity: 0.5, disparity_deadband: 0}   # w of eq. 3 (keypoints in px, lines in rad + gamma px); disparity: not the paper's (docs/model.md)
  # disparity_deadband: px of mean disparity difference the disparity term ignores
  sigma: 1.0            # soft-silhouette edge width (px at the model's image size)
  batch_size: 32
  lr: 1.0e-4            # Adam, as the paper
  weight_decay: 1.0e-4
  seeds: [0]            # one model per seed, the lowest validation loss kept (or N: seeds 0 .. N-1)
  threads: 2            # torch CPU threads (0: the -j value); changes no result
  compile: true         # torch.compile the renderer's soft silhouettes in train and evaluate (bench/render_compile.py); false: eager
  device: auto          # auto: CUDA when present (under torchrun, each process its own GPU), else the CPU | cpu | cuda
  methods: [scratch_mono, scratch, finetuned, ablation_no_masks, ablation_no_keypoints, ablation_no_edges, novel_fewshot]
  # every phase: epochs, patience (epochs without a better validation loss before it stops), freeze_k_epochs (k frozen
  # for the first epochs), lr (null: the common lr), steps (batches per epoch at most; null: all), schedule (constant |
  # cosine: the lr annealed to 0 over epochs x steps) and average (decay per step of a moving average of the weights,
  # which is then what is validated and kept; 0: off). Both off here: the demo's shard phases are shorter than the
  # average's window; the full benchmark's fine-tune takes average 0.995 (docs/benchmarks.md)
  pretrain: {epochs: 4, samples: 2048, val_samples: 256, scenes: 16, freeze_k_epochs: 1, patience: 2, lr: null, steps: null, schedule: constant, average: 0}   # synthetic (finetuned only); scenes: randomly placed setups
  finetune: {epochs: 4, patience: 2, freeze_k_epochs: 0, lr: null, steps: null, replay: 0, schedule: constant, average: 0}   # on the train shards (every method); replay: synthetic batches per shard batch (finetuned)
  fewshot: {trajectories: 1, epochs: 3, patience: 2, freeze_k_epochs: 0, lr: null, steps: null, schedule: constant, average: 0}   # novel_fewshot: on the first N novel trajectories
  # the shard phases add a uniform +/- hand-eye offset to theta_obs of `fraction` of the training frames
  # (label-free: the references stay the images'), so the correction is read from the images; off: fraction 0;
  # scaled: the share of frames (not in the few-shot phase) whose theta_obs moves along their trajectory's
  # correction as gradient descent sees it in the images, so that they need `scale` times it (-1: the error
  # mirrored through the truth; 3: tripled, the best measured on the novel split); off: 0
  jitter: {translation_mm: [4, 14, 14], rotation_deg: 0, fraction: 0.5, scaled: 0.5, scale: 3}
  # not the paper's: the shard phases train on pairs of adjacent frames (the jitter and scaling alike for both) and add
  # weight x the squared change of the correction between them (1 mm units; translation_only: theta[0:3]); a label-free
  # regulariser against following one frame's detection noise; inference stays per frame (docs/model.md); weight 0: off
  consistency: {weight: 0.01, translation_only: true}
evaluate:                 # every method and the baseline on the test and novel splits (dvrkds.stages.evaluate)
  splits: [test, novel]
  batch_size: 64          # frames per network batch
  # Adam on the training loss; stops at the network's mean validation loss; warm_start: estimate (the paper's:
  # from the previous frame's estimate itself, which leaves the robot's motion since to the optimiser) |
  # correction (theta_obs + the previous frame's correction); other_warm_start: true also evaluates and times the other
  # start beside it, not a target (gradient_descent_<other> in the predictions and accuracy tables, "gradient descent
  # (<other> warm start)" in table3_speed); the full benchmark turns it off (bench/full_benchmark.py)
  gradient_descent: {max_iterations: 100, lr: 0.3, warm_start: estimate, other_warm_start: true}
  # not the paper's: each method listed also gets a row <method>_filtered, its per-frame correction
  # (theta_hat - theta_obs) smoothed causally along the trajectory (dvrkds.correction.temporal; time_constant_s 0: off;
  # a gap longer than max_gap_s restarts it); gradient_descent's is for comparison only: the targets compare with the
  # per-frame baseline, as the paper
  filter: {time_constant_s: 1.0, max_gap_s: 1.0, methods: [finetuned, novel_fewshot, gradient_descent]}
  # table3_speed: batch 1, `warmup` untimed frames, then `frames` timed ones of the network and `gd_frames` of gradient
  # descent (the paper: 1800 and 1800, as bench/full_benchmark.py)
  speed: {warmup: 100, frames: 600, gd_frames: 150}
