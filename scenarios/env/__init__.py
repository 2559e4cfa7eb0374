"""Gymnasium environments for greeter behaviour tuning: ``SocioGesture/Greeter-v0`` and ``SocioGesture/GreeterParams-v0``.

``gym.make("scenarios.env:SocioGesture/Greeter-v0", traces="data/traces/lab.npz")`` imports this
module and makes the environment (fast mode); ``mode="full"`` runs the MuJoCo world instead.
"""

import gymnasium as gym

ENV_IDS = {
    "SocioGesture/Greeter-v0": "scenarios.env.greeter_env:GreeterEnv",
    "SocioGesture/GreeterParams-v0": "scenarios.env.greeter_env:GreeterParamsEnv",
}

for _env_id, _entry_point in ENV_IDS.items():
    if _env_id not in gym.registry:
        gym.register(id=_env_id, entry_point=_entry_point)
