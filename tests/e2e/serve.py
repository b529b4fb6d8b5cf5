"""``python -m tests.e2e.serve ARGS``: uvicorn's command line, with every thread's stack written to
the log on SIGUSR1 (``LiveServer.thread_dump``), so a browser test that times out can say where the
server was."""

import faulthandler
import signal
import sys

from uvicorn.main import main

if __name__ == "__main__":
    faulthandler.register(signal.SIGUSR1, file=sys.stderr, all_threads=True)
    main()
