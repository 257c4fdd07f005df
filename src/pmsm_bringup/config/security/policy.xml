<?xml version="1.0" encoding="UTF-8"?>
<!-- Written by pmsm_bringup.security_policy (do not edit): the graph's enclaves
     and what each may publish, subscribe, serve and call (doc/safety.md). -->
<policy version="0.2.0">
  <enclaves>
    <enclave path="/pmsm/sim_plant">
      <profiles>
        <profile ns="/pmsm" node="sim_plant">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
            <topic>speed</topic>
            <topic>~/applied_voltage</topic>
            <topic>~/applied_load</topic>
            <topic>~/status</topic>
            <topic>/clock</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/parameter_events</topic>
            <topic>/clock</topic>
            <topic>voltage_command</topic>
            <topic>load_torque</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/reset</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/pmsm/daq_bridge">
      <profiles>
        <profile ns="/pmsm" node="daq_bridge">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
            <topic>speed</topic>
            <topic>~/applied_voltage</topic>
            <topic>~/status</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/parameter_events</topic>
            <topic>/clock</topic>
            <topic>voltage_command</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/reset</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/pmsm/fstpid_controller">
      <profiles>
        <profile ns="/pmsm" node="fstpid_controller">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
            <topic>voltage_command</topic>
            <topic>~/state</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/parameter_events</topic>
            <topic>/clock</topic>
            <topic>speed</topic>
            <topic>speed_reference</topic>
            <topic>voltage_command</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/reset</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/pmsm/identification">
      <profiles>
        <profile ns="/pmsm" node="identification">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/parameter_events</topic>
            <topic>/clock</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/identify</service>
          </services>
          <services request="ALLOW">
            <service>fstpid_controller/describe_parameters</service>
            <service>fstpid_controller/get_parameter_types</service>
            <service>fstpid_controller/get_parameters</service>
            <service>fstpid_controller/get_type_description</service>
            <service>fstpid_controller/list_parameters</service>
            <service>fstpid_controller/set_parameters</service>
            <service>fstpid_controller/set_parameters_atomically</service>
            <service>sim_plant/reset</service>
            <service>daq_bridge/reset</service>
          </services>
        </profile>
        <profile ns="/pmsm" node="identification_loop">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
            <topic>voltage_command</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/parameter_events</topic>
            <topic>/clock</topic>
            <topic>speed</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/pmsm/acs_tuner">
      <profiles>
        <profile ns="/pmsm" node="acs_tuner">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
            <topic>~/progress</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/parameter_events</topic>
            <topic>/clock</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/tune</service>
          </services>
          <services request="ALLOW">
            <service>fstpid_controller/describe_parameters</service>
            <service>fstpid_controller/get_parameter_types</service>
            <service>fstpid_controller/get_parameters</service>
            <service>fstpid_controller/get_type_description</service>
            <service>fstpid_controller/list_parameters</service>
            <service>fstpid_controller/set_parameters</service>
            <service>fstpid_controller/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/pmsm/drift_watch">
      <profiles>
        <profile ns="/pmsm" node="drift_watch">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
            <topic>~/events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/parameter_events</topic>
            <topic>/clock</topic>
            <topic>speed</topic>
            <topic>voltage_command</topic>
            <topic>identification/result</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/rearm</service>
          </services>
          <services request="ALLOW">
            <service>acs_tuner/get_parameters</service>
            <service>acs_tuner/set_parameters_atomically</service>
            <service>acs_tuner/tune</service>
            <service>fstpid_controller/set_parameters</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/pmsm/recorder">
      <profiles>
        <profile ns="/pmsm" node="recorder">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/parameter_events</topic>
            <topic>/clock</topic>
            <topic>speed</topic>
            <topic>voltage_command</topic>
            <topic>speed_reference</topic>
            <topic>load_torque</topic>
            <topic>sim_plant/applied_voltage</topic>
            <topic>sim_plant/applied_load</topic>
            <topic>daq_bridge/applied_voltage</topic>
            <topic>fstpid_controller/state</topic>
            <topic>sim_plant/status</topic>
            <topic>daq_bridge/status</topic>
            <topic>acs_tuner/progress</topic>
            <topic>drift_watch/events</topic>
            <topic>identification/result</topic>
            <topic>/diagnostics</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/pmsm/view">
      <profiles>
        <profile ns="/pmsm" node="view">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/parameter_events</topic>
            <topic>/clock</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
        </profile>
        <profile ns="/pmsm" node="view_reader">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/parameter_events</topic>
            <topic>/clock</topic>
            <topic>speed</topic>
            <topic>voltage_command</topic>
            <topic>speed_reference</topic>
            <topic>load_torque</topic>
            <topic>sim_plant/applied_voltage</topic>
            <topic>sim_plant/applied_load</topic>
            <topic>daq_bridge/applied_voltage</topic>
            <topic>fstpid_controller/state</topic>
            <topic>sim_plant/status</topic>
            <topic>daq_bridge/status</topic>
            <topic>acs_tuner/progress</topic>
            <topic>drift_watch/events</topic>
            <topic>identification/result</topic>
            <topic>/diagnostics</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/pmsm/operator">
      <profiles>
        <profile ns="/pmsm" node="operator">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
            <topic>speed_reference</topic>
            <topic>load_torque</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/parameter_events</topic>
            <topic>/clock</topic>
            <topic>speed</topic>
            <topic>voltage_command</topic>
            <topic>speed_reference</topic>
            <topic>load_torque</topic>
            <topic>sim_plant/applied_voltage</topic>
            <topic>sim_plant/applied_load</topic>
            <topic>daq_bridge/applied_voltage</topic>
            <topic>fstpid_controller/state</topic>
            <topic>sim_plant/status</topic>
            <topic>daq_bridge/status</topic>
            <topic>acs_tuner/progress</topic>
            <topic>drift_watch/events</topic>
            <topic>identification/result</topic>
            <topic>/diagnostics</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
          <services request="ALLOW">
            <service>sim_plant/describe_parameters</service>
            <service>sim_plant/get_parameter_types</service>
            <service>sim_plant/get_parameters</service>
            <service>sim_plant/get_type_description</service>
            <service>sim_plant/list_parameters</service>
            <service>sim_plant/set_parameters</service>
            <service>sim_plant/set_parameters_atomically</service>
            <service>daq_bridge/describe_parameters</service>
            <service>daq_bridge/get_parameter_types</service>
            <service>daq_bridge/get_parameters</service>
            <service>daq_bridge/get_type_description</service>
            <service>daq_bridge/list_parameters</service>
            <service>daq_bridge/set_parameters</service>
            <service>daq_bridge/set_parameters_atomically</service>
            <service>fstpid_controller/describe_parameters</service>
            <service>fstpid_controller/get_parameter_types</service>
            <service>fstpid_controller/get_parameters</service>
            <service>fstpid_controller/get_type_description</service>
            <service>fstpid_controller/list_parameters</service>
            <service>fstpid_controller/set_parameters</service>
            <service>fstpid_controller/set_parameters_atomically</service>
            <service>identification/describe_parameters</service>
            <service>identification/get_parameter_types</service>
            <service>identification/get_parameters</service>
            <service>identification/get_type_description</service>
            <service>identification/list_parameters</service>
            <service>identification/set_parameters</service>
            <service>identification/set_parameters_atomically</service>
            <service>acs_tuner/describe_parameters</service>
            <service>acs_tuner/get_parameter_types</service>
            <service>acs_tuner/get_parameters</service>
            <service>acs_tuner/get_type_description</service>
            <service>acs_tuner/list_parameters</service>
            <service>acs_tuner/set_parameters</service>
            <service>acs_tuner/set_parameters_atomically</service>
            <service>sim_plant/reset</service>
            <service>daq_bridge/reset</service>
            <service>fstpid_controller/reset</service>
            <service>identification/identify</service>
            <service>acs_tuner/tune</service>
          </services>
        </profile>
      </profiles>
    </enclave>
  </enclaves>
</policy>
