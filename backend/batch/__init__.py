"""Batches over session archives on Dask distributed (``imucap batch``): one task per session,
each through the single-session path of ``imucap export``.

- :mod:`backend.batch.job`: what to make of a session and the task that makes it;
- :mod:`backend.batch.location`: a folder or an fsspec URL, to read sessions from and write files to;
- :mod:`backend.batch.run`: the cluster, the run;
- :mod:`backend.batch.progress`: the progress bar and the closing summary.
"""
