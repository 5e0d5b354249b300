"""The pipeline: scenario files to planner instances, plan files, the model loop.

Everything here is a function of files: a scenario becomes an OPTWIND instance (``prepare``,
cached by content hash), schemas meet planner types in one place (``convert``), plans are read
and written (``plan_io``, ``team_io``), and the model loop renders, reconstructs and evaluates a
plan's images (``model_loop``, ``model_table``). No process, no bus: the onboard layer and the
command line build on it.
"""
