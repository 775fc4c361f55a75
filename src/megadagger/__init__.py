"""megadagger: interactive imitation learning from multiple imperfect experts (MEGA-DAgger).

Subpackages (dependencies point downwards only)::

    experiments  -> il, scenarios -> experts -> tracks, sim

``il`` is domain-agnostic and imports none of the racing packages.
"""

__version__ = "0.1.0"
