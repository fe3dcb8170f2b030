"""REMAC: masked action chunking finetuning (SPEC section 3) and its pieces."""
