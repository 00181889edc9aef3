# @package _global_
# The project's defaults (DESIGN.md 7, last column): this protocol changes nothing.
