"""The web server: the FastAPI app factory, its context, auth, settings, routers and services."""
