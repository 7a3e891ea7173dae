"""Environment layer: TaskBatch, the batched pursuit-evasion env, scenarios, feasibility."""
