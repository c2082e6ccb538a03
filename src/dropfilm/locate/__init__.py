"""Per-frame measurement: the roundel, the aircraft axis, the store; and tracking.

Modules: ``edges`` (subpixel edge profiles, robust line fits), ``roundel``,
``axis`` (the fuselage reference edge), ``store``, ``track`` (a film's frames in
order, with prediction and recovery).
"""
