"""Commands on top of everything else: benchmarks, stress campaigns, step profiles."""
