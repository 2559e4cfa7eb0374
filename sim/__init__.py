"""The MuJoCo harness: world, avatars, sensors, motion generation."""
