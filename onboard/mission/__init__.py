"""Missions: the MISSION protocol (upload, download), the plan's checks, and the executor that flies a
plan through the mode machine (:mod:`onboard.mission.service` joins them for the onboard node)."""
