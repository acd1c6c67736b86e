"""Registrations of the other packages' egos, opponents and value sources (see
``dgshield.registry``)."""
