"""The MetaWorld task suite in MJX (the paper's second benchmark): a Sawyer-like hand on a mocap weld
(:mod:`envs.metaworld.scene`), MetaWorld's action, observation and protocol (:mod:`envs.metaworld.base`), and the
five tasks Assembly, DoorClose, CoffeePush, LeverPull and StickPull (one module each)."""
