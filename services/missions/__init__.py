"""Whole simulated missions: the runners that start a scheduler and a rover per team member
(``mission``, ``mission_team``) and the audits that judge what was flown (``mission_audit``,
``mission_team_audit``)."""
