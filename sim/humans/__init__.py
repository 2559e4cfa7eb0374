"""Skinned human avatars: the MakeHuman base mesh (CC0) bound as MuJoCo skins to the avatar's mocap bodies."""
