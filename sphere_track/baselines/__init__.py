"""Baselines the paper does not have, written only against the public extension point
(``_target_`` and :mod:`sphere_track.interfaces`), as a user's own planner would be."""
