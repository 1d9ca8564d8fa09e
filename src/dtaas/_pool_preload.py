"""Imported by the batch pool's fork server (the ``forkserver`` preload of
:func:`dtaas.batch.run_batch`): it loads the compiled closed loop once, in the server, so that
every worker forked from the server starts with the kernels in memory."""

from .batch import _warm

_warm()
