# The dvrkds pipeline (a DVC-compatible subset of dvc.yaml; docs/engine.md). Each data stage's logic is
# dvrkds.stages.<stage>; pipeline/<stage>.py finds each input by the path declared here.
# Per-trajectory stages declare meta.items: only the trajectories whose inputs changed re-run.
stages:
  ingest:
    desc: read each trajectory's bag into per-topic tables, recorded image payloads and a QC record
    cmd: python pipeline/ingest.py
    deps: [data/raw/manifest.yaml, data/raw, pipeline/ingest.py]
    params: [ingest]
    outs: [data/interim/ingest]
    meta:
      items:
        manifest: data/raw/manifest.yaml
        deps: ["data/raw/{bag}"]           # the record's bag (confined to data/raw by the stage)
        outs: ["data/interim/ingest/{item}"]
  lag:
    desc: the video's lag behind the joints per trajectory, from the tool's image motion against the tracker's or the joints'
    cmd: python pipeline/lag.py
    deps: [data/raw/manifest.yaml, data/raw, data/interim/ingest, calib, pipeline/lag.py]
    params: [lag, segment, sync.max_interpolation_gap_s, features.min_likelihood]
    outs: [data/interim/lag]
    meta:
      items:
        manifest: data/raw/manifest.yaml
        deps: ["data/interim/ingest/{item}", "data/raw/{item}", "calib/{calibration}/left.yaml", "calib/{calibration}/right.yaml",
               "calib/{calibration}/registration.yaml", "calib/{calibration}/tracker.yaml?"]
        outs: ["data/interim/lag/{item}"]
  sync:
    desc: stereo pairs resampled to sync.rate_hz (keyed by their index in the recording), joints interpolated at their instants (stamp minus sync.lag)
    cmd: python pipeline/sync.py
    deps: [data/raw/manifest.yaml, data/interim/ingest, data/interim/lag, pipeline/sync.py]
    params: [sync]
    outs: [data/interim/sync]
    meta:
      items:
        manifest: data/raw/manifest.yaml
        deps: ["data/interim/ingest/{item}", "data/interim/lag/{item}"]
        outs: ["data/interim/sync/{item}"]
  rectify:
    desc: undistorted and rectified stereo images from calib/<set>/left.yaml and right.yaml
    cmd: python pipeline/rectify.py
    deps: [data/raw/manifest.yaml, data/interim/ingest, data/interim/sync, calib, pipeline/rectify.py]
    params: [rectify]
    outs: [data/interim/rectify]
    meta:
      items:
        manifest: data/raw/manifest.yaml
        deps: ["data/interim/ingest/{item}", "data/interim/sync/{item}", "calib/{calibration}/left.yaml", "calib/{calibration}/right.yaml"]
        outs: ["data/interim/rectify/{item}"]
  segment:
    desc: tool masks per camera (classical HSV back-end by default; with segment.prior, guided by the silhouette of theta_obs)
    cmd: python pipeline/segment.py
    deps: [data/raw/manifest.yaml, data/interim/rectify, data/interim/labels, pipeline/segment.py]
    params: [segment]
    outs: [data/interim/segment]
    meta:
      items:
        manifest: data/raw/manifest.yaml
        deps: ["data/interim/rectify/{item}", "data/interim/labels/{item}"]
        outs: ["data/interim/segment/{item}"]
  features:
    desc: shaft edge lines (Canny + Hough) and DeepLabCut keypoints in rectified coordinates
    cmd: python pipeline/features.py
    deps: [data/raw/manifest.yaml, data/raw, data/interim/sync, data/interim/segment, data/interim/labels, calib, pipeline/features.py]
    params: [features]
    outs: [data/interim/features]
    meta:
      items:
        manifest: data/raw/manifest.yaml
        deps: ["data/interim/sync/{item}", "data/interim/segment/{item}", "data/interim/labels/{item}", "data/raw/{item}",
               "calib/{calibration}/left.yaml", "calib/{calibration}/right.yaml"]
        outs: ["data/interim/features/{item}"]
  labels:
    desc: Kalman/RTS-smoothed tracker ground truth and the noisy joint-based observation per frame
    cmd: python pipeline/labels.py
    deps: [data/raw/manifest.yaml, data/interim/ingest, data/interim/sync, calib, pipeline/labels.py]
    params: [labels]
    outs: [data/interim/labels]
    meta:
      items:
        manifest: data/raw/manifest.yaml
        # the set's folder: its tracker.yaml is tracked when there, and a set without one (a recording without a tracker) is valid
        deps: ["data/interim/ingest/{item}", "data/interim/sync/{item}", "calib/{calibration}/tracker.yaml?", "calib/{calibration}/registration.yaml"]  # ?: optional (no tracker)
        outs: ["data/interim/labels/{item}"]
  split:
    desc: trajectories to train / validation / test (7:1:2 per scenario, stable) and novel
    cmd: python pipeline/split.py
    deps: [data/raw/manifest.yaml, pipeline/split.py]
    params: [split]
    outs: [data/interim/split.yaml]
  shards:
    desc: Parquet shards (Hugging Face naming) with meta/info.json and meta/stats.json
    cmd: python pipeline/shards.py
    deps: [data/raw/manifest.yaml, data/interim/sync, data/interim/rectify, data/interim/segment, data/interim/features, data/interim/labels, data/interim/split.yaml, calib, pipeline/shards.py]
    params: [shards]
    outs: [data/shards]
  train:
    desc: the correction network of every method, self-supervised through the renderer (synthetic pretraining, shard fine-tuning)
    cmd: python pipeline/train.py
    deps: [data/shards, pipeline/train.py]
    params: [train]
    outs: [data/models]
  evaluate:
    desc: every method and the gradient-descent baseline on the test and novel splits -> tables, predictions, plots, speed
    cmd: python pipeline/evaluate.py
    deps: [data/shards, data/models, data/interim/rectify, pipeline/evaluate.py]   # rectify: the image under the Fig. 1 outlines
    params: [train, evaluate]
    outs: [data/reports]
