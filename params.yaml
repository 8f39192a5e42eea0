# Every tunable number of the pipeline, one section per stage (stages.yaml names what each uses).
ingest:
  topics: {}            # overrides of the dVRK CRTK topic names (dvrkds.bags.TopicMap keys)
  max_gap_s: 0.2        # a gap longer than this in a stream is reported in QC
sync:
  rate_hz: 30
  stereo_tolerance_ms: 5.0
  max_interpolation_gap_s: 0.05
rectify:
  jpeg_quality: 95
  interpolation: linear
segment:
  backend: hsv          # hsv | sam2 | files
  sam2_checkpoint: ""
  masks_dir: ""
features:
  canny_low: 50
  canny_high: 150
  hough_threshold: 40
  min_likelihood: 0.6
labels:
  max_dropout_s: 0.25
  process_noise_pos: 0.5     # m/s^2 (white-acceleration model)
  process_noise_rot: 5.0     # rad/s^2
  measurement_noise_pos: 0.00012
  measurement_noise_rot: 0.002
split:
  seed: 0
  ratios: [0.7, 0.1, 0.2]
shards:
  target_mb: 256
  include_images: false
