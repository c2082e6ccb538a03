"""The seed's full drop tank (length 3.0 m, mass 199.5 kg, c.g. 1.815 m from the tail, pitch inertia
55.6 kg m^2, reference area 0.0707 m^2) at the seed's flight condition (110 m/s, 1.112 kg/m^3), filmed
at 64 frames/s from frame 1: the configuration the tests share (synth's clean-a/b/c store)."""

from dropfilm.config import Film, FilmConfig, Flight, Store

STORE = Store(3.0, 199.5, 1.815, 55.6, 0.0707)
FLIGHT = Flight(110.0, 1.112)
CONFIG = FilmConfig(STORE, FLIGHT, Film(64.0, 1))
