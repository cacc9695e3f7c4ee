"""How to run it: plans (derived numbers), template rendering, the Python driver and the deck export."""
