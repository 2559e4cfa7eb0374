"""What every part of ``sg`` shares: data types, interfaces, the skeleton layout, file writing, shipped assets."""
