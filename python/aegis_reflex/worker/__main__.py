"""``python -m aegis_reflex.worker``: serve the runner on this process's stdin and stdout."""

from .protocol import main

if __name__ == "__main__":
    raise SystemExit(main())
