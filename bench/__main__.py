"""``python -m bench``: :func:`bench.cli.main`; a SIGINT or SIGTERM while the bench's
modules are still being imported prints one line too."""
import sys

from bench.progress import catch_signals, interrupt_status

try:
    with catch_signals():
        from bench.cli import main
except KeyboardInterrupt as exc:
    message, code = interrupt_status(exc)
    print(message, file=sys.stderr)
    raise SystemExit(code) from None

raise SystemExit(main())
