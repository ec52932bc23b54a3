"""Accuracy measures: orientation and trajectory errors, plausibility, the whole chain against a truth."""
