"""Identification (dropfilm.identify), the models it fits (dropfilm.aero, dropfilm.dynamics, dropfilm.effects) and its command."""
