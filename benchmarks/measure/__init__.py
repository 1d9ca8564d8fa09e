"""The measured pieces of ``benchmarks/run.py``, one measurement each.

Every piece module has ``measure(settings) -> {"results": {...}, "details": {...}}``: its
figures under the keys of ``benchmarks/results.json`` and its raw timings (docs/performance.md
explains both). :mod:`.common` holds what they share.
"""
