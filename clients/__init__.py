"""The vehicles' side: the ground truth of a closed-loop run (``world``), human and CAV
drivers (``drivers``), scenarios (``scenario``), the real-time virtual fleet (``fleet``),
the on-board unit (``obu``) and a vehicle's end of the wire (``wire``: its state
message and the one ``Link`` protocol every transport adapter satisfies).

Below the experiments and the command, beside the daemon: of the daemon it imports
only the wire schema, ``service.messages`` (an import-linter contract holds it).
"""

__all__: list[str] = []
