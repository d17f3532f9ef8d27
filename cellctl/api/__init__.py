"""The REST API of the cell (docs/service.md): routers per domain under /api/v1, a
lifespan that owns start-up and clean-up, bearer tokens with roles. It reads the
runtime through the supervisor and its shared-memory view, never the controller."""
