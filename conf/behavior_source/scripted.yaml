# @package behavior
# envs.controllers.ScriptedController: no checkpoint needed (about 45% success, full annulus).
kind: scripted
action_mode: paper
gain: 8.0
