"""`pam-actuator identify`: measure a rig's valves, volumes and arm (fits, excitation, session)."""
