"""The live engine: the pipeline from samples to poses, actors, pose publishing, the calibration wizard."""
