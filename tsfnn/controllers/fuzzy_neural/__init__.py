"""The paper's T-S fuzzy-neural controller (``[controller] type = "tsfnn"``) and the pieces only it uses.

- :mod:`.controller`: the control law (17), the robust compensator (19)-(20) and the update law (21);
- :mod:`.fuzzy`: the membership functions, the rule base and the normalised firing strengths, eqs. (8)-(9);
- :mod:`.identification`: the identifying update law, a repair of (21) offered as an option, not the paper.
"""

from .controller import Config, build

__all__ = ["Config", "build"]
