"""Behaviour policy: online SAC with back-stepping experience replay (BER)."""
