"""`dvrkds run | status | dag`: the pipeline engine's verbs."""
