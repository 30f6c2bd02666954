"""``python -m tipcast.cli``: the ``tipcast`` command."""

from tipcast.cli.main import main

main()
