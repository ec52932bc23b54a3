"""One router per resource: health, nodes, sessions (+ downloads), playback, calibration, live."""
