"""The physics model builders: geometry, gas network, joint (rivets, bellows), structure (FE and modes), multibody (Pinocchio)."""
