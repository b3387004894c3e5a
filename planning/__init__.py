"""Planning: map loading, room extraction, dose planning, audit and routes.

This package knows nothing of behaviour trees, drivers or the app; it can be used
and tested alone.
"""
