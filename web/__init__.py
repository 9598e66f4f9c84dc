"""The operator console: a viser dashboard over the REST API and the Zenoh bus.

The entry point is ``web.dashboard``.
"""
