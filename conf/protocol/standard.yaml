# @package _global_
# The project's defaults (docs/design.md section 8, column `standard`): this protocol
# changes nothing.
