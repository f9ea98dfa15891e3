"""The RSU daemon and the `apg` command: everything with I/O."""

__all__: list[str] = []
