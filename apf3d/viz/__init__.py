"""Everything that draws: HTML replays, the live viewer and matplotlib plots (the only place that
imports meshcat or matplotlib)."""
