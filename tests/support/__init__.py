"""What the tests use that is not a test: shared paths and helpers (:mod:`tests.support.common`), the NumPy
references of the compiled paths, the plugin systems and stored reference numbers, and the drivers of
``make test`` (:mod:`tests.support.shards`), ``make bench`` (:mod:`tests.support.benchmarks`) and ``make mutate``
(:mod:`tests.support.mutation`). Test modules import from here, never from one another."""
