"""The top-level keys of the input files other than an experiment: a sweep (``tsfnn batch``) and a claims file
(``tsfnn check``). Kept apart from their readers (:mod:`tsfnn.batch.sweep`, :mod:`tsfnn.claims`) so that
:func:`tsfnn.config.wrong_file_hint` can say which command reads a file given to another without importing them."""

SWEEP_KEYS = (
    "base",
    "name",
    "description",
    "set",
    "grid",
    "zip",
    "cases",
    "seeds",
    "repeats",
    "seed_keys",
    "keep",
    "case_timeout_s",
)

CLAIMS_KEYS = ("sweep", "confidence", "claim")
