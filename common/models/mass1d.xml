<!--
  The 1-DoF example of the paper's section IV-A (after Ferraguti et al. 2013): a point mass
  M = 10 kg on a frictionless horizontal slide. Task space = joint space: the end-effector site
  "ee" moves with the slide, so x = q and J = [1].
-->
<mujoco model="mass1d">
  <compiler angle="radian"/>
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 -9.81"/>
  <worldbody>
    <body name="mass">
      <inertial pos="0 0 0" mass="10" diaginertia="0.1 0.1 0.1"/>
      <joint name="slide" type="slide" axis="1 0 0" damping="0" frictionloss="0"/>
      <geom type="box" size="0.1 0.1 0.1" contype="0" conaffinity="0"/>
      <site name="ee" pos="0 0 0" size="0.01"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="slide_motor" joint="slide"/>
  </actuator>
</mujoco>
