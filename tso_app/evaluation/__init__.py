"""The evaluation wing: episodes and their workers (``episodes``), ``evaluate`` (local
processes), the Ray episode actors (``ray_episodes``) over the generic Ray plumbing
(``ray_backend``, which training uses too), Table I (``table``, ``paper``), the sweeps and the
benchmark (``bench``)."""
