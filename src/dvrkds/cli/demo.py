"""`dvrkds demo`: the README's main job."""
