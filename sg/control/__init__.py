"""Greeter control interface: what a policy observes and the Policy protocol."""

from sg.control.observation import GreeterObservation, PersonState, make_observation
from sg.control.policy import Policy

__all__ = ["GreeterObservation", "PersonState", "Policy", "make_observation"]
