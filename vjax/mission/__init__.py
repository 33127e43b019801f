"""The complete autonomous valve-turning mission (issue 12), by architecture level.

Kormushev et al., "Robot Learning for Persistent Autonomy" §2-3 (four levels); Carrera et al. 2012,
2014; Ahmadzadeh et al. 2013. Modules, bottom up:

* :mod:`.execution`   -- execution level: vehicle station keeping and thrust allocation, the arm's
  eq. 11 joint velocities with limits (2014), the hybrid force/motion push (chapter eq. 2).
* :mod:`.sensing`     -- simulated camera / AHRS / F/T read from the MJX world and the online EKF
  (2012 §3.1) that fuses them in the valve frame.
* :mod:`.layer1`      -- layer 1: the 8-DoF DMP learned from scripted tele-operation demonstrations
  recorded in the MJX world.
* :mod:`.layer2`      -- layer 2: RFDM-2 (approach) and RFDM-3 (contact) on the estimates, as the
  DMP's phase rate and direction.
* :mod:`.operational` -- operational level: approach / push / turn / retract finite state machine,
  contact detection from the F/T signal, back-off.
* :mod:`.tactical`    -- tactical level: retries, a blocked valve reported (not forced).
* :mod:`.strategic`   -- strategic level: the next valve, the mission over valves.
* :mod:`.mission`     -- ``MissionConfig`` and the pure ``mission(key, config, ...) -> Outcome``.
* :mod:`.layer3`      -- layer 3: apprenticeship tuning of the RFDMs in the mission world.
"""
