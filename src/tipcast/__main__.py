"""``python -m tipcast``: the ``tipcast`` command."""

from tipcast.cli.main import main

main()
