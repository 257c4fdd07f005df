# Drive profile 'usb6008' as node parameters, for nodes started without
# $PMSM_PROFILE (PMSM_PROFILE=usb6008 gives the same values).
# Generated from pmsm_common/profiles/usb6008.yaml by
# pmsm_common.drive.wildcard_params_text; test/test_config_defaults.py checks that
# it is current.
/**:
  ros__parameters:
    rate_hz: 100.0
    speed_per_volt: 31.41592653589793
    u_min: 0.0
    u_max: 5.0
    max_speed: 314.1592653589793
    num: [21440.0]
    den: [1.0, 92.0, 22044.0]
    i_min: -5.0
    i_max: 5.0
    io_delay: 0.002
    io_jitter: 0.001
    max_rate_hz: 150.0
    ai_max_rate_hz: 10000.0
    loop.ts: 0.01
    loop.u_min: 0.0
    loop.u_max: 5.0
    loop.io_delay: 0.002
