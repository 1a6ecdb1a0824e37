"""RQ workers of the ``plans`` and ``replays`` queues (``python -m services.worker QUEUE``)."""
