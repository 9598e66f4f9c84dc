"""The operator console: a viser dashboard over the REST API and the Zenoh bus (``web.dashboard``)."""
