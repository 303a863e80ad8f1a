"""A hindsight run's actor (or, with --test, its evaluator) stepping a
Gymnasium environment: the launcher starts it as ``PYTHON -m
hindsight.actor`` with the ``actor`` binary's arguments when the run's
``env.kind`` is ``gymnasium``. The loop is the Rust actor's own."""

import sys

from . import _native


def main() -> int:
    return _native.run_actor(sys.argv[1:])


if __name__ == "__main__":
    sys.exit(main())
