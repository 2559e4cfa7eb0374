"""Greeter behaviour policies (each implements ``sg.control.Policy``)."""

from policies.conservative import ConservativeParams, ConservativeParamsError, ConservativePolicy

__all__ = ["ConservativeParams", "ConservativeParamsError", "ConservativePolicy"]
