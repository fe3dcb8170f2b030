"""Base-policy training (the system around a policy; the Trainer owns the loop)."""
