"""Imported by the batch's forkserver (``tsfnn.batch.PRELOAD``): warms the imports and the T-S FNN kernel once,
before the workers are forked from it."""

from .worker import _warm_up

_warm_up()
