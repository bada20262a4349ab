<?xml version="1.0"?>
<!--
  MAVLink 2 dialect of the hsv-slpv service (Zhang et al. 2019 vehicle).
  Standard HIL messages cannot carry hypersonic speeds (HIL_STATE_QUATERNION stores velocity as
  int16 cm/s, max 327 m/s), so the plant state and the actuator command travel in private
  messages (ids 52000+) with IEEE double fields: the service must reproduce the offline
  simulation to floating-point round-off. Units follow interfaces/state.py (ft, ft/s, rad).
  Every message carries the simulated time time_usec and the control step index it refers to.
  Two clocks: the simulation's (the plant's t_s from the flight's t = 0; every time_usec and t_s,
  the dwell and T-portion times, the injection start times; the vehicle's clock of the stock
  messages too: time_boot_ms and time_usec of ATTITUDE, GLOBAL_POSITION_INT, ALTITUDE and
  HOME_POSITION), and the flight controller's monotonic wall clock (compute_us, cycle_us only).
-->
<mavlink>
  <include>common.xml</include>
  <version>1</version>
  <dialect>52</dialect>
  <enums>
    <enum name="HSV_STATE_FLAGS" bitmask="true">
      <description>Flags of HSV_VEHICLE_STATE.</description>
      <entry value="1" name="HSV_STATE_FLAG_LOCKSTEP"><description>The plant waits for the command answering this step.</description></entry>
      <entry value="2" name="HSV_STATE_FLAG_FINAL"><description>Last state of the flight: no command is expected.</description></entry>
      <entry value="8" name="HSV_STATE_FLAG_INITIAL"><description>Initial state, sent once before the first control step: the controller resets on it and answers nothing.</description></entry>
      <entry value="4" name="HSV_STATE_FLAG_INPUT_SATURATED"><description>The previous command was clipped to the actuator limits by the plant.</description></entry>
      <entry value="16" name="HSV_STATE_FLAG_RESUME"><description>First state sent to a controller that re-joins a running flight; preceded by the plant's last applied command (bumpless start).</description></entry>
    </enum>
    <enum name="HSV_COMMAND_FLAGS" bitmask="true">
      <description>Flags of HSV_ACTUATOR_COMMAND.</description>
      <entry value="1" name="HSV_COMMAND_FLAG_SATURATED_PHI"><description>phi was clipped to its limits by the controller.</description></entry>
      <entry value="2" name="HSV_COMMAND_FLAG_SATURATED_DELTA_E"><description>delta_e was clipped to its limits by the controller.</description></entry>
    </enum>
    <enum name="MAV_CMD">
      <description>Fault and disturbance injection (interfaces/injection.py); param7 is the simulated start time in s (negative: the next control step).</description>
      <entry value="52100" name="MAV_CMD_HSV_INJECT_GUST" hasLocation="false" isDestination="false">
        <description>Airspeed and/or angle-of-attack gust added to the aerodynamic terms: a pulse of the given duration, or a step (duration 0).</description>
        <param index="1" label="Alpha" units="deg">Angle-of-attack perturbation.</param>
        <param index="2" label="Airspeed" units="ft/s">Airspeed perturbation.</param>
        <param index="3" label="Duration" units="s" minValue="0">Pulse duration; 0 for a step.</param>
        <param index="4" reserved="true" default="0"/>
        <param index="5" reserved="true" default="0"/>
        <param index="6" reserved="true" default="0"/>
        <param index="7" label="Start" units="s">Simulated start time; negative for the next control step.</param>
      </entry>
      <entry value="52101" name="MAV_CMD_HSV_INJECT_KICK" hasLocation="false" isDestination="false">
        <description>State kick added once at a control-step boundary.</description>
        <param index="1" label="Altitude" units="ft">Added to H.</param>
        <param index="2" label="Velocity" units="ft/s">Added to V.</param>
        <param index="3" label="Alpha" units="deg">Added to alpha.</param>
        <param index="4" label="Pitch rate" units="deg/s">Added to Q.</param>
        <param index="5" reserved="true" default="0"/>
        <param index="6" reserved="true" default="0"/>
        <param index="7" label="Start" units="s">Simulated start time; negative for the next control step.</param>
      </entry>
      <entry value="52102" name="MAV_CMD_HSV_INJECT_ACTUATOR" hasLocation="false" isDestination="false">
        <description>Actuator fault: stuck at the applied position, or effectiveness scaled, for a duration.</description>
        <param index="1" label="Channel" minValue="1" maxValue="3" increment="1">1 phi, 2 delta_e, 3 both.</param>
        <param index="2" label="Mode" minValue="0" maxValue="1" increment="1">0 stuck, 1 scaled effectiveness.</param>
        <param index="3" label="Effectiveness" minValue="0" maxValue="1">Factor on the applied command (mode 1).</param>
        <param index="4" label="Duration" units="s" minValue="0">Fault duration; 0 for the rest of the flight.</param>
        <param index="5" reserved="true" default="0"/>
        <param index="6" reserved="true" default="0"/>
        <param index="7" label="Start" units="s">Simulated start time; negative for the next control step.</param>
      </entry>
      <entry value="52103" name="MAV_CMD_HSV_INJECT_LINK_DROP" hasLocation="false" isDestination="false">
        <description>Plant link dropped for N control periods (the start step's command and the next N - 1 states are lost).</description>
        <param index="1" label="Periods" minValue="1" increment="1">Control periods N.</param>
        <param index="2" reserved="true" default="0"/>
        <param index="3" reserved="true" default="0"/>
        <param index="4" reserved="true" default="0"/>
        <param index="5" reserved="true" default="0"/>
        <param index="6" reserved="true" default="0"/>
        <param index="7" label="Start" units="s">Simulated start time; negative for the next control step.</param>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="52000" name="HSV_VEHICLE_STATE">
      <description>Plant to controller: the full vehicle state x_k at control step k (paper eq. 1; the simulator stands in for navigation).</description>
      <field type="uint64_t" name="time_usec" units="us">Simulated time of the state since the start of the flight.</field>
      <field type="uint32_t" name="step">Control step index k (0-based).</field>
      <field type="uint32_t" name="plant_step">Plant integration step index at this state.</field>
      <field type="double" name="t_s" units="s">Simulated time the plant integrates (exact; time_usec is its rounding).</field>
      <field type="double" name="altitude_ft">Altitude H, ft.</field>
      <field type="double" name="velocity_ftps">Velocity V, ft/s.</field>
      <field type="double" name="alpha_rad">Angle of attack alpha, rad.</field>
      <field type="double" name="theta_rad">Pitch angle theta, rad.</field>
      <field type="double" name="pitch_rate_radps">Pitch rate Q, rad/s.</field>
      <field type="double" name="eta1">First flexible mode amplitude eta1.</field>
      <field type="double" name="eta1_dot_per_s">Rate of eta1, 1/s.</field>
      <field type="double" name="eta2">Second flexible mode amplitude eta2.</field>
      <field type="double" name="eta2_dot_per_s">Rate of eta2, 1/s.</field>
      <field type="uint32_t" name="deadline_misses">Control steps so far whose command was late or missing (real-time mode).</field>
      <field type="uint8_t" name="flags" enum="HSV_STATE_FLAGS">HSV_STATE_FLAGS bitmask.</field>
      <extensions/>
      <field type="float" name="truth_w1_ftps" units="ft/s">Simulator truth, for the record only (the law never reads it): the additive disturbance w1 on H' at t_s.</field>
      <field type="float" name="truth_w2_ftps2" units="ft/s/s">Simulator truth, for the record only: the additive disturbance w2 on V' at t_s.</field>
      <field type="float" name="truth_gust_u_ftps" units="ft/s">Simulator truth, for the record only: the airspeed gust (turbulence plus injection) held over the control period that ended at this state.</field>
      <field type="float" name="truth_gust_alpha_rad" units="rad">Simulator truth, for the record only: the angle-of-attack gust (turbulence plus injection) held over the control period that ended at this state.</field>
    </message>
    <message id="52001" name="HSV_ACTUATOR_COMMAND">
      <description>Controller to plant: the input u_k answering HSV_VEHICLE_STATE step k, held for one control period (zero-order hold).</description>
      <field type="uint64_t" name="time_usec" units="us">Simulated time of the state this command answers.</field>
      <field type="uint32_t" name="step">Control step index k this command answers.</field>
      <field type="double" name="phi">Fuel-equivalence ratio phi (dimensionless).</field>
      <field type="double" name="delta_e_rad">Elevator deflection delta_e, rad.</field>
      <field type="float" name="compute_us" units="us">Wall time (the controller's monotonic clock) from receiving the state to sending this command.</field>
      <field type="uint8_t" name="mode">Active mode sigma (1-based).</field>
      <field type="uint8_t" name="flags" enum="HSV_COMMAND_FLAGS">HSV_COMMAND_FLAGS bitmask.</field>
    </message>
    <message id="52002" name="HSV_CONTROLLER_STATUS">
      <description>Controller to ground stations: switched-LPV law and dwell-time supervisor status (paper eqs. 14, 17). Sent from component 25 (COMPONENT_ID_HSV, MAV_COMP_ID_USER1), as HSV_TELEMETRY: the autopilot's (1) sequence numbers stay whole for a station that cannot parse the HSV_* messages.</description>
      <field type="uint64_t" name="time_usec" units="us">Simulated time of the last state processed.</field>
      <field type="uint32_t" name="step">Control step index of the last state processed.</field>
      <field type="float" name="sched_velocity_ftps">Scheduling point: velocity V, ft/s.</field>
      <field type="float" name="sched_altitude_ft">Scheduling point: altitude H, ft.</field>
      <field type="float" name="dwell_elapsed_s" units="s">Time spent in the active mode since the last switch (simulated).</field>
      <field type="float" name="dwell_required_s" units="s">Dwell-time bound tau* of the active mode (Corollary 1), simulated time.</field>
      <field type="float[6]" name="weights">Bernstein tensor-product weights lambda_k (k = 2 i_V + j_H).</field>
      <field type="float" name="lyapunov">Lyapunov function value V_sigma(x_cl).</field>
      <field type="float" name="commanded_altitude_ft">Altitude commanded by the operator (prefilter target), ft.</field>
      <field type="float" name="commanded_velocity_ftps">Velocity commanded by the operator (prefilter target), ft/s.</field>
      <field type="float" name="reference_altitude_ft">Prefiltered altitude reference the law tracks, ft.</field>
      <field type="float" name="reference_velocity_ftps">Prefiltered velocity reference the law tracks, ft/s.</field>
      <field type="float" name="phi">Last fuel-equivalence ratio command.</field>
      <field type="float" name="delta_e_rad">Last elevator command, rad.</field>
      <field type="uint32_t" name="switches">Mode switches so far.</field>
      <field type="uint32_t" name="deadline_misses">Plant-reported deadline misses so far.</field>
      <field type="uint32_t" name="states_received">HSV_VEHICLE_STATE messages processed.</field>
      <field type="uint32_t" name="commands_refused">Reference commands refused so far.</field>
      <field type="uint8_t" name="mode">Active mode sigma (1-based).</field>
      <field type="uint8_t" name="mode_proposed">Mode the scheduling point lies in (1-based); differs from mode while the supervisor waits.</field>
      <field type="uint8_t" name="waiting">1 while a switch waits for the dwell time.</field>
      <field type="uint8_t" name="plant_link">1 while the plant link is up.</field>
    </message>
    <message id="52003" name="HSV_INJECTION">
      <description>Controller to plant: a fault or disturbance injection (interfaces/injection.py), sent just before the HSV_ACTUATOR_COMMAND of the step it starts at.</description>
      <field type="uint64_t" name="time_usec" units="us">Simulated time of the start step.</field>
      <field type="uint32_t" name="step">Control step k the injection starts at.</field>
      <field type="uint32_t" name="n_steps">Control steps it lasts (0: the rest of the flight).</field>
      <field type="double[4]" name="values">Kind-specific values (interfaces/injection.py Injection.values).</field>
      <field type="uint16_t" name="seq">Sequence number of the injection in this flight.</field>
      <field type="uint8_t" name="kind">Kind bit: 1 gust, 2 kick, 4 actuator, 8 link drop.</field>
    </message>
    <message id="52004" name="HSV_TELEMETRY">
      <description>One control step as the flight controller saw and answered it: the fields of interfaces/topics.py TelemetrySample with its types (the zenoh telemetry record), sent every control step (or every N-th) to a ground station that asked for it with MAV_CMD_SET_MESSAGE_INTERVAL. A controller without a zenoh library (the C flight software) reaches the zenoh topics and the recording through it.</description>
      <field type="double" name="t_s" units="s">Simulated time of the state.</field>
      <field type="uint32_t" name="step">Control step index k.</field>
      <field type="double" name="altitude_ft">Altitude H, ft.</field>
      <field type="double" name="velocity_ftps">Velocity V, ft/s.</field>
      <field type="double" name="alpha_rad">Angle of attack, rad.</field>
      <field type="double" name="theta_rad">Pitch angle, rad.</field>
      <field type="double" name="pitch_rate_radps">Pitch rate Q, rad/s.</field>
      <field type="double" name="eta1">First flexible mode amplitude.</field>
      <field type="double" name="eta1_dot_per_s">Rate of eta1, 1/s.</field>
      <field type="double" name="eta2">Second flexible mode amplitude.</field>
      <field type="double" name="eta2_dot_per_s">Rate of eta2, 1/s.</field>
      <field type="double" name="phi">Fuel-equivalence ratio command.</field>
      <field type="double" name="delta_e_rad">Elevator command, rad.</field>
      <field type="double" name="reference_altitude_ft">Prefiltered altitude reference, ft.</field>
      <field type="double" name="reference_velocity_ftps">Prefiltered velocity reference, ft/s.</field>
      <field type="double" name="commanded_altitude_ft">Operator's altitude target, ft.</field>
      <field type="double" name="commanded_velocity_ftps">Operator's velocity target, ft/s.</field>
      <field type="double" name="lyapunov">Lyapunov function value V_sigma(x_cl).</field>
      <field type="float" name="dwell_elapsed_s" units="s">Time in the active mode since the last switch (simulated).</field>
      <field type="float" name="dwell_required_s" units="s">Dwell-time bound of the active mode, simulated time.</field>
      <field type="float[6]" name="weights">Bernstein weights lambda_k (TelemetrySample w0..w5).</field>
      <field type="float" name="compute_us" units="us">Wall time (the controller's monotonic clock) from the state's arrival to the command.</field>
      <field type="uint8_t" name="mode">Active mode (1-based).</field>
      <field type="uint8_t" name="mode_proposed">Proposed mode (1-based).</field>
      <field type="uint8_t" name="waiting">1 while a switch waits for the dwell time.</field>
      <field type="uint8_t" name="flags">Saturation and anti-windup bits (interfaces/topics.py FLAG_*).</field>
      <field type="uint32_t" name="switches">Mode switches so far.</field>
      <field type="uint32_t" name="deadline_misses">Plant-reported deadline misses so far.</field>
      <field type="uint8_t" name="injection">Injection kinds acting at this step (1 gust, 2 kick, 4 actuator, 8 link drop).</field>
      <field type="float" name="cycle_us" units="us">Wall time (the controller's monotonic clock) between the previous state's arrival and this one's.</field>
      <field type="float" name="t_portion_elapsed_s" units="s">Closed length of the open T-portion, simulated time.</field>
      <field type="uint32_t" name="t_portion_switches">Switches in the open T-portion.</field>
      <field type="uint8_t" name="switch_allowed">1 when leaving the active mode now keeps the switching record admissible.</field>
      <field type="float" name="truth_w1_ftps" units="ft/s">Simulator truth: w1 on H'.</field>
      <field type="float" name="truth_w2_ftps2" units="ft/s/s">Simulator truth: w2 on V'.</field>
      <field type="float" name="truth_gust_u_ftps" units="ft/s">Simulator truth: airspeed gust.</field>
      <field type="float" name="truth_gust_alpha_rad" units="rad">Simulator truth: angle-of-attack gust.</field>
    </message>
  </messages>
</mavlink>
