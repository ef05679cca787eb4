<!--
  octovox_jax drone: the thesis' Unity rigidbody as an MJCF model.

  Frames and units: metres, seconds, z up. The scene volume is the box [0, size); the values below are
  for a 32 x 32 x 16 m scene (island-small). octovox_jax.physics.model.build_model loads this file
  through mujoco.MjSpec and rewrites the wall positions, the capsule, the mass, the timestep, the
  solver and the contact parameters from a DroneConfig, so this file stays a valid model on its own.

  Degrees of freedom: slide x, slide y, slide z (world axes, because they come before the hinge in the
  body's joint list) and a hinge about z (yaw). Roll and pitch have no DOF, as Unity's frozen
  rotation X/Z. qpos = (x, y, z, yaw) of the capsule centre, qvel = world linear velocity + yaw rate.

  Forces: none in the model. Gravity is off (the drone hovers) and there is no joint damping: Unity's
  VelocityChange impulses and PhysX's drag are applied each step as qfrc_applied (see drone.py), which
  keeps the Euler step exact and lets the C engine replay the very same forces.

  Contacts: only the drone hull against the ground and the four boundary walls (hull contype=1,
  conaffinity=0; static geoms contype=0, conaffinity=1; static geoms never collide with each other).
  Obstacles and objects are not in the model: they are checked against the occupancy grid
  (collision.py), because every MJX contact pair costs solver work for every env. The ceiling is
  present but collision-disabled (contype=conaffinity=0) unless DroneConfig.ceiling is set.

  The one material is needed: mjx.ray in MJX 3.17 fails on a model without materials.
-->
<mujoco model="octovox_drone">
  <compiler angle="radian" autolimits="true"/>

  <!-- Euler is the cheapest integrator and, with no damping or velocity-dependent forces in the
       model, it is exactly PhysX's semi-implicit step (v += dt * a, then x += dt * v). -->
  <option timestep="0.02" gravity="0 0 0" integrator="Euler" solver="Newton" iterations="1"
          ls_iterations="4" cone="pyramidal" jacobian="dense">
    <flag eulerdamp="disable" frictionloss="disable" limit="disable" equality="disable"
          spring="disable" damper="disable" gravity="disable" actuation="disable" sensor="disable"
          filterparent="disable"/>
  </option>

  <asset>
    <material name="octovox_default" rgba="0.6 0.65 0.7 1"/>
  </asset>

  <default>
    <!-- Frictionless contacts by default (DroneConfig.condim, cheaper); with condim 3 the friction
         is Unity's default PhysicMaterial 0.6. No bounce either way (MuJoCo contacts are
         inelastic). -->
    <geom material="octovox_default" friction="0.6 0.005 0.0001" condim="1"/>
    <default class="static">
      <geom type="plane" size="0 0 1" contype="0" conaffinity="1"/>
    </default>
  </default>

  <worldbody>
    <geom name="ground" class="static" pos="16 16 0" zaxis="0 0 1"/>
    <geom name="wall_x0" class="static" pos="0 16 8" zaxis="1 0 0"/>
    <geom name="wall_x1" class="static" pos="32 16 8" zaxis="-1 0 0"/>
    <geom name="wall_y0" class="static" pos="16 0 8" zaxis="0 1 0"/>
    <geom name="wall_y1" class="static" pos="16 32 8" zaxis="0 -1 0"/>
    <geom name="ceiling" class="static" pos="16 16 16" zaxis="0 0 -1" contype="0" conaffinity="0"/>

    <body name="drone" pos="0 0 0">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <!-- Unity capsule: radius 0.4, total height 1.5 (caps included), along the up axis. MuJoCo's
           capsule size is (radius, half-length of the cylinder) = (0.4, 0.35). -->
      <geom name="hull" type="capsule" size="0.4 0.35" mass="10" contype="1" conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>
