"""The HTTP API of the service (FastAPI): see :func:`service.api.app.create_app`."""
