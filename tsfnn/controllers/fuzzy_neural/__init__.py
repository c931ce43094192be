"""The paper's T-S fuzzy-neural controller (``[controller] type = "tsfnn"``) and the pieces only it uses.

- :mod:`.controller`: the control law (17), the robust compensator (19)-(20) and the update law (21);
- :mod:`.fuzzy`: the membership functions, the rule base and the normalised firing strengths, eqs. (8)-(9);
- :mod:`.identification`: the identifying update law, a repair of (21) offered as an option, not the paper.

``Config`` and ``build`` are :mod:`.controller`'s, imported when first asked for: importing the package (as the
compiled loop's disk cache does for :mod:`.kernel`'s type, whatever the run's controller) imports nothing else.
"""

__all__ = ["Config", "build"]


def __getattr__(name: str):
    if name in __all__:
        from . import controller

        return getattr(controller, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
