# @package behavior
# The trained behaviour policy (SAC + BER); its checkpoint fixes the action mode.
kind: checkpoint
checkpoint: checkpoints/behavior
