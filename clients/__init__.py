"""The vehicles' side: scenarios, simulator, drivers, fleet."""

__all__: list[str] = []
