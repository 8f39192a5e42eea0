# The dvrkds pipeline (a DVC-compatible subset of dvc.yaml; see README "Pipeline engine").
# Per-trajectory stages declare meta.items: only the trajectories whose inputs changed re-run.
stages:
  ingest:
    desc: read each trajectory's bag into per-topic tables, recorded image payloads and a QC record
    cmd: python pipeline/ingest.py
    deps: [data/raw/manifest.yaml, data/raw, pipeline/ingest.py]
    params: [ingest]
    outs: [data/work/ingest]
    meta:
      items:
        manifest: data/raw/manifest.yaml
        deps: ["data/raw/{item}"]
        outs: ["data/work/ingest/{item}"]
  sync:
    desc: stereo pairs at the camera rate, joints interpolated to the frame stamps
    cmd: python pipeline/sync.py
    deps: [data/raw/manifest.yaml, data/work/ingest, pipeline/sync.py]
    params: [sync]
    outs: [data/work/sync]
    meta:
      items:
        manifest: data/raw/manifest.yaml
        deps: ["data/work/ingest/{item}"]
        outs: ["data/work/sync/{item}"]
  rectify:
    desc: undistorted and rectified stereo images from calib/<set>/left.yaml and right.yaml
    cmd: python pipeline/rectify.py
    deps: [data/raw/manifest.yaml, data/work/ingest, data/work/sync, calib, pipeline/rectify.py]
    params: [rectify]
    outs: [data/work/rectify]
    meta:
      items:
        manifest: data/raw/manifest.yaml
        deps: ["data/work/ingest/{item}", "data/work/sync/{item}", "calib/{calibration}/left.yaml", "calib/{calibration}/right.yaml"]
        outs: ["data/work/rectify/{item}"]
  segment:
    desc: tool masks per camera (classical HSV back-end by default)
    cmd: python pipeline/segment.py
    deps: [data/raw/manifest.yaml, data/work/rectify, pipeline/segment.py]
    params: [segment]
    outs: [data/work/segment]
    meta:
      items:
        manifest: data/raw/manifest.yaml
        deps: ["data/work/rectify/{item}"]
        outs: ["data/work/segment/{item}"]
  features:
    desc: shaft edge lines (Canny + Hough) and DeepLabCut keypoints in rectified coordinates
    cmd: python pipeline/features.py
    deps: [data/raw/manifest.yaml, data/raw, data/work/sync, data/work/segment, calib, pipeline/features.py]
    params: [features]
    outs: [data/work/features]
    meta:
      items:
        manifest: data/raw/manifest.yaml
        deps: ["data/work/sync/{item}", "data/work/segment/{item}", "data/raw/{item}", "calib/{calibration}/left.yaml", "calib/{calibration}/right.yaml"]
        outs: ["data/work/features/{item}"]
  labels:
    desc: Kalman/RTS-smoothed tracker ground truth and the noisy joint-based observation per frame
    cmd: python pipeline/labels.py
    deps: [data/raw/manifest.yaml, data/work/ingest, data/work/sync, calib, pipeline/labels.py]
    params: [labels]
    outs: [data/work/labels]
    meta:
      items:
        manifest: data/raw/manifest.yaml
        deps: ["data/work/ingest/{item}", "data/work/sync/{item}", "calib/{calibration}/tracker.yaml", "calib/{calibration}/registration.yaml"]
        outs: ["data/work/labels/{item}"]
  split:
    desc: trajectories to train / validation / test (7:1:2 per scenario, stable) and novel
    cmd: python pipeline/split.py
    deps: [data/raw/manifest.yaml, pipeline/split.py]
    params: [split]
    outs: [data/work/split.yaml]
  shards:
    desc: Parquet shards (Hugging Face naming) with meta/info.json and meta/stats.json
    cmd: python pipeline/shards.py
    deps: [data/raw/manifest.yaml, data/work/sync, data/work/rectify, data/work/segment, data/work/features, data/work/labels, data/work/split.yaml, calib, pipeline/shards.py]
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
    deps: [data/shards, data/models, data/work/rectify, pipeline/evaluate.py]   # rectify: the image under the Fig. 1 outlines
    params: [train, evaluate]
    outs: [data/reports]
