"""Sessions on disk: one folder per session (the source of truth), an SQLite index, the
recorder, offline processing for exports, and playback. Layout in ``docs/api.md``."""
