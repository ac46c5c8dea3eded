<?xml version="1.0"?>
<!-- The ofnav MAVLink 2 dialect: common.xml plus what it lacks for an optic-flow autopilot.
     It includes development.xml (which includes common.xml) for the standard flight-modes messages,
     AVAILABLE_MODES and CURRENT_MODE, which have not yet moved to common.xml.
     Message ids 53000-53099 and command ids 53100-53199 are ofnav's own (unused by every dialect
     pymavlink ships). Units are in the field names as well as in the units attribute. -->
<mavlink>
  <include>development.xml</include>
  <version>3</version>
  <dialect>53</dialect>
  <enums>
    <enum name="OFNAV_FLIGHT_MODE">
      <description>The flight modes, sent in HEARTBEAT.custom_mode and set with MAV_CMD_DO_SET_MODE (param2).</description>
      <entry value="0" name="OFNAV_FLIGHT_MODE_DISARMED">
        <description>Motors off.</description>
      </entry>
      <entry value="1" name="OFNAV_FLIGHT_MODE_IDLE">
        <description>Armed on the ground, rotors at idle, waiting for a take-off; disarms by itself after a timeout.</description>
      </entry>
      <entry value="2" name="OFNAV_FLIGHT_MODE_TAKEOFF">
        <description>Automatic climb to the commanded height, then HOVER.</description>
      </entry>
      <entry value="3" name="OFNAV_FLIGHT_MODE_HOVER">
        <description>Hold the current position (or zero velocity where no position is estimated) and height.</description>
      </entry>
      <entry value="4" name="OFNAV_FLIGHT_MODE_VELOCITY">
        <description>Track a velocity reference from the GCS or a pre-programmed profile.</description>
      </entry>
      <entry value="5" name="OFNAV_FLIGHT_MODE_POSITION">
        <description>Track a position reference from the GCS or a pre-programmed trajectory.</description>
      </entry>
      <entry value="6" name="OFNAV_FLIGHT_MODE_LAND">
        <description>Automatic descent and touchdown, then DISARMED.</description>
      </entry>
      <entry value="7" name="OFNAV_FLIGHT_MODE_MANUAL">
        <description>The pilot flies with MANUAL_CONTROL: roll and pitch angles, yaw rate and thrust.</description>
      </entry>
      <entry value="8" name="OFNAV_FLIGHT_MODE_EMERGENCY_LAND">
        <description>Failsafe: level attitude, descend at a fixed rate on barometer and IMU alone, disarm on touchdown.</description>
      </entry>
    </enum>
    <enum name="OFNAV_FLOW_FLAGS" bitmask="true">
      <description>Per-vector flags of OFNAV_FLOW_FIELD.</description>
      <entry value="1" name="OFNAV_FLOW_FLAGS_VALID">
        <description>The vector is a measurement the estimator may use.</description>
      </entry>
      <entry value="2" name="OFNAV_FLOW_FLAGS_OUT_OF_IMAGE">
        <description>The patch or its search area left the image.</description>
      </entry>
      <entry value="4" name="OFNAV_FLOW_FLAGS_LOW_TEXTURE">
        <description>Too little texture for a reliable match.</description>
      </entry>
      <entry value="8" name="OFNAV_FLOW_FLAGS_SEARCH_ENLARGED">
        <description>The block-matching search area was enlarged (flow discontinuity or bad prediction).</description>
      </entry>
      <entry value="16" name="OFNAV_FLOW_FLAGS_GATED">
        <description>The per-vector Kalman filter rejected the measurement as an outlier.</description>
      </entry>
      <entry value="32" name="OFNAV_FLOW_FLAGS_LK_NOT_CONVERGED">
        <description>The Lucas-Kanade refinement did not converge.</description>
      </entry>
    </enum>
    <enum name="OFNAV_PREDICTION_MODE">
      <description>How the ground predicted the search centres (paper section 3.1).</description>
      <entry value="0" name="OFNAV_PREDICTION_MODE_NONE">
        <description>No prediction from the vehicle: the search is centred on the per-vector Kalman filter's own prediction (the last flow) where it is tracking, else on zero displacement, and widened.</description>
      </entry>
      <entry value="1" name="OFNAV_PREDICTION_MODE_ROTATION">
        <description>Rotational flow from the vehicle's gyro rates only (the rest from the per-vector Kalman filter's track where it is tracking).</description>
      </entry>
      <entry value="2" name="OFNAV_PREDICTION_MODE_FULL">
        <description>Gyro rates with the vehicle's predicted velocity and depths (eqs. 1 and 14).</description>
      </entry>
    </enum>
    <enum name="OFNAV_VISION_HEALTH" bitmask="true">
      <description>Health flags of OFNAV_VISION_STATE.</description>
      <entry value="1" name="OFNAV_VISION_HEALTH_INITIALISED">
        <description>The estimator has been initialised.</description>
      </entry>
      <entry value="2" name="OFNAV_VISION_HEALTH_FLOW_OK">
        <description>Valid flow was used recently.</description>
      </entry>
      <entry value="4" name="OFNAV_VISION_HEALTH_COASTING">
        <description>No flow update in the last period: predicting on the IMU alone.</description>
      </entry>
      <entry value="8" name="OFNAV_VISION_HEALTH_UNHEALTHY">
        <description>Coasted too long or inconsistent: not to be flown on.</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="53000" name="OFNAV_FLOW_FIELD">
      <description>The optic flow at the 9 image regions between two video frames (ground to vehicle, 10 Hz). Image coordinates are centred on the principal point, x right and y down the image (protocol.camera).</description>
      <field type="uint64_t" name="time_usec" units="us">Time of the newer frame.</field>
      <field type="uint64_t" name="time_prev_usec" units="us">Time of the older frame; the flow is the displacement between the two over their interval.</field>
      <field type="uint32_t" name="seq">Flow field sequence number.</field>
      <field type="float[9]" name="x_px" units="px">Position of each point in the newer frame, x. The flow is the displacement of the scene point seen there since the older frame, divided by time_usec - time_prev_usec.</field>
      <field type="float[9]" name="y_px" units="px">Position of each point in the newer frame, y.</field>
      <field type="float[9]" name="flow_x_pxps" units="px/s">Optic flow, x. NaN where not valid.</field>
      <field type="float[9]" name="flow_y_pxps" units="px/s">Optic flow, y. NaN where not valid.</field>
      <field type="uint8_t[9]" name="quality">Quality 0 (none) to 255 (best).</field>
      <field type="uint8_t[9]" name="flags" enum="OFNAV_FLOW_FLAGS">Per-vector flags.</field>
      <field type="uint8_t[9]" name="search_radius_px" units="px">Final block-matching search radius.</field>
      <field type="uint8_t" name="prediction_mode" enum="OFNAV_PREDICTION_MODE">How the search centres were predicted.</field>
    </message>
    <message id="53001" name="OFNAV_FLOW_PREDICTION">
      <description>The vehicle's prediction for the next flow computation (vehicle to ground, paper section 3.1): the search centres follow from eq. 14 with these values.</description>
      <field type="uint64_t" name="time_usec" units="us">Time the prediction holds for.</field>
      <field type="float[3]" name="gyro_frd_radps" units="rad/s">Bias-corrected angular rate, body FRD.</field>
      <field type="float[3]" name="velocity_frd_mps" units="m/s">Predicted velocity, body FRD.</field>
      <field type="float[9]" name="depth_m" units="m">Predicted depth of each region along the optical axis.</field>
      <field type="uint8_t" name="valid">1 when velocity and depths are usable, 0 when only the rates are.</field>
    </message>
    <message id="53002" name="OFNAV_VISION_STATE">
      <description>The vision estimator's state (vehicle to ground).</description>
      <field type="uint64_t" name="time_usec" units="us">Time of the estimate.</field>
      <field type="float[3]" name="velocity_frd_mps" units="m/s">Velocity, body FRD.</field>
      <field type="float[3]" name="velocity_std_mps" units="m/s">Standard deviation of each velocity component.</field>
      <field type="float" name="height_m" units="m">Height above the ground.</field>
      <field type="float" name="height_std_m" units="m">Standard deviation of the height.</field>
      <field type="float[9]" name="depth_m" units="m">Estimated depth of each region.</field>
      <field type="float[2]" name="odometer_ne_m" units="m">Visual odometer position, north and east of the take-off point.</field>
      <field type="float" name="nis">Normalised innovation squared of the last flow update.</field>
      <field type="uint8_t" name="vectors_used">Number of flow vectors used in the last update.</field>
      <field type="uint16_t" name="health" enum="OFNAV_VISION_HEALTH">Health flags.</field>
    </message>
    <message id="53003" name="OFNAV_SIM_TRUTH">
      <description>Simulator ground truth (simulator to ground, for evaluation and display only; never read by the flight software).</description>
      <field type="uint64_t" name="time_usec" units="us">Simulation time.</field>
      <field type="float[3]" name="position_ned_m" units="m">Centre of mass, world NED (origin on the ground below the take-off point).</field>
      <field type="float[3]" name="velocity_ned_mps" units="m/s">Velocity, world NED.</field>
      <field type="float[4]" name="q_wxyz">Attitude quaternion (w, x, y, z), body FRD to world NED.</field>
      <field type="float[3]" name="rates_frd_radps" units="rad/s">Angular velocity, body FRD.</field>
      <field type="float[3]" name="wind_ned_mps" units="m/s">Wind at the vehicle, world NED.</field>
      <field type="float[4]" name="rotor_speed_radps" units="rad/s">Rotor speeds.</field>
      <field type="float" name="camera_height_m" units="m">Height of the camera above the ground.</field>
      <field type="uint8_t" name="on_ground">1 when resting on the ground.</field>
    </message>
    <message id="53004" name="OFNAV_ACTUATOR_WRENCH">
      <description>The flight controller's output (vehicle wiring, 50 Hz): collective thrust and body torques, applied by the motor mixer.</description>
      <field type="uint64_t" name="time_usec" units="us">Time of the command.</field>
      <field type="float" name="thrust_n" units="N">Collective thrust along body -z (up), non-negative.</field>
      <field type="float[3]" name="torque_frd_nm" units="N.m">Torques about the body FRD axes.</field>
      <field type="uint8_t" name="armed">0: motors stopped whatever the other fields say.</field>
    </message>
  </messages>
</mavlink>
