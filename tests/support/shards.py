"""``make test``: the fast suite in n pytest processes at once, each running every n-th test.

``python -m tests.support.shards [n] [pytest arguments...]``. One process per core: the end-to-end tests are mostly
waiting on one core each, so two shards take about half the time of one run. The first shard prints as it
goes; the others' output follows when they finish. The exit code is the first nonzero one among the shards.
(pytest-xdist does this with work stealing; it is not among the project's dependencies, and an even split by
test index suffices here: see ``pytest_collection_modifyitems`` in ``tests/conftest.py``.)
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile

#: ``SPC_TEST_SHARD=k/n``: the shard a pytest process runs (read by ``pytest_collection_modifyitems`` in
#: ``tests/conftest.py``): every n-th test from the k-th
SHARD = "SPC_TEST_SHARD"


def main(argv: list[str]) -> int:
    try:
        n = int(argv[0]) if argv else 2
    except ValueError:
        print(f"tests.support.shards: the first argument is the number of shards, got {argv[0]!r}", file=sys.stderr)
        return 2
    if n < 1:
        print(f"tests.support.shards: the number of shards must be at least 1, got {n}", file=sys.stderr)
        return 2
    command = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *argv[1:]]
    shards = []
    for k in range(n):
        # one BLAS thread per shard: n shards of multithreaded (spinning) OpenBLAS oversubscribe n cores
        env = dict(os.environ, **{SHARD: f"{k}/{n}", "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"})
        out = None if k == 0 else tempfile.TemporaryFile()
        shards.append((k, out, subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, env=env)))
    code = 0
    for k, out, process in shards:
        returned = process.wait()
        if out is not None:
            out.seek(0)
            sys.stdout.write(f"\n== shard {k + 1} of {n} ==\n" + out.read().decode(errors="replace"))
            out.close()
        code = code or returned
    sys.stdout.flush()
    return code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
