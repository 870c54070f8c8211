"""formation_keeper.nodes package."""
