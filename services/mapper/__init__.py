"""The RQ worker of the ``maps`` queue: builds class maps into the shared cache
(``python -m services.mapper``)."""
