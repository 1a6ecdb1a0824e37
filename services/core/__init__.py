"""What the API, the mapper and the workers share: settings, Redis keys, jobs, the map cache,
mission / replay bookkeeping and metrics. No HTTP here, and no heavy work."""
