"""Greeter control: what a policy observes, the paper's conservative policy, the safety distances."""

from sg.control.observation import GreeterObservation, PersonState, make_observation

__all__ = ["GreeterObservation", "PersonState", "make_observation"]
