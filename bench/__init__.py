"""The benchmarks, run from the repository root as ``python -m bench.<name>``
(``bench/README.md``); the write-ups and result tables sit beside them."""
