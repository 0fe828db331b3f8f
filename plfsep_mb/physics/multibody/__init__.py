"""Rigid sectors on Pinocchio and their modal (flexible) state."""
