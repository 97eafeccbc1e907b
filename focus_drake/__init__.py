"""focus-drake: FOCUS (focused adaptation of learned dynamics) as a Drake systems framework.

Layout: ``scenario`` (typed YAML configs), ``rope`` and ``diagrams`` (Drake builders),
``systems`` (reusable LeafSystems), ``env`` (environment step), ``data`` (crash-safe
datasets), ``learning`` and ``planning`` (pure torch/numpy cores, no Drake), ``cli``.
"""

__version__ = "0.1.0"
