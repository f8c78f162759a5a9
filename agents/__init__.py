"""Controller math (pure), the realization u -> V_n (pure), and the agent process."""
