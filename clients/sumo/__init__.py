"""SUMO co-simulation: the RSU coordinating CAVs among SUMO's own human drivers
(DESIGN.md section 1, ``clients/sumo``). ``net`` writes a SUMO network from the map."""
