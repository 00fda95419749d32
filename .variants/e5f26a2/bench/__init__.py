"""Benchmarks, apart from the tests: ``python3 build.py bench`` (``suite``) runs them all; ``gpu_session.sh``
is the GPU machine's call."""
