"""Gymnasium environments for greeter behaviour tuning: ``SocioGesture/Greeter-v0`` and ``SocioGesture/GreeterParams-v0``.

``gym.make("scenarios.env:SocioGesture/Greeter-v0")`` imports this module and makes the environment in
fast mode on the small shipped trace set (``assets/traces/lab01.npz``); ``traces="data/traces/lab.npz"``
replays your own recording (``python -m scenarios.env.traces``), and ``mode="full"`` runs the MuJoCo
world instead. Importing ``scenarios`` registers the ids too, so ``gym.make("SocioGesture/Greeter-v0")``
works after ``import scenarios``.
"""

import gymnasium as gym

ENV_IDS = {
    "SocioGesture/Greeter-v0": "scenarios.env.greeter_env:GreeterEnv",
    "SocioGesture/GreeterParams-v0": "scenarios.env.greeter_env:GreeterParamsEnv",
}

for _env_id, _entry_point in ENV_IDS.items():
    if _env_id not in gym.registry:
        gym.register(id=_env_id, entry_point=_entry_point)
