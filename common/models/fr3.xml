<!--
  Franka Research 3 (FR3), written by the vicmpc project from published figures:
    kinematics  franka_description robots/fer/kinematics.yaml (joint origins, URDF convention)
    inertials   franka_description robots/fr3/inertials.yaml (link frame, inertia about the COM)
    limits      Franka FCI control-parameters-joint-fr3.csv (conservative set)
    passive     armature / damping / frictionloss identified in torque control (MuJoCo Menagerie
                franka_fr3, 2025-04-25)
  Primitive geometry only, for looks; contacts are disabled (contype/conaffinity 0).
  Torque motors are limited to the FR3 joint torque limits. The end-effector site "ee" is the
  flange (0.107 m along link 7's z). The emulator switches damping and frictionloss off for an
  ideal arm (vicmpc.common.plant.MujocoPlant(friction=False)).
-->
<mujoco model="fr3">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 -9.81"/>
  <default>
    <geom contype="0" conaffinity="0" rgba="0.9 0.9 0.9 1"/>
    <joint axis="0 0 1" damping="0.21"/>
    <default class="big">
      <joint armature="0.195"/>
    </default>
    <default class="small">
      <joint armature="0.074"/>
    </default>
  </default>
  <worldbody>
    <body name="fr3_link0">
      <inertial pos="-0.0172 0.0004 0.0745" mass="2.3966"
                fullinertia="0.0090 0.0115 0.0085 0.0 0.0020 0.0"/>
      <geom type="cylinder" size="0.06 0.07" pos="0 0 0.07"/>
      <body name="fr3_link1" pos="0 0 0.333">
        <inertial pos="0.0000004128 -0.0181251324 -0.0386035970" mass="2.9274653454"
                  fullinertia="0.023927316485107913 0.0224821613275756 0.006350098258530016 1.3317903455714081e-05 -0.00011404774918616684 -0.0019950320628240115"/>
        <joint name="fr3_joint1" class="big" range="-2.7437 2.7437" frictionloss="1.137"/>
        <geom type="capsule" size="0.06" fromto="0 0 -0.2 0 0 0"/>
        <body name="fr3_link2" euler="-1.5707963267948966 0 0">
          <inertial pos="0.0031828864 -0.0743221644 0.0088146084" mass="2.9355370338"
                    fullinertia="0.041938946257609425 0.02514514885014724 0.06170214472888839 0.00020257331521090626 0.004077784227179924 -0.0042252158006570156"/>
          <joint name="fr3_joint2" class="big" range="-1.7837 1.7837" frictionloss="1.137"/>
          <geom type="capsule" size="0.06" fromto="0 0 0 0 -0.2 0"/>
          <body name="fr3_link3" pos="0 -0.316 0" euler="1.5707963267948966 0 0">
            <inertial pos="0.0407015686 -0.0048200565 -0.0289730823" mass="2.2449013699"
                      fullinertia="0.02410142547240885 0.01974053266708178 0.019044494482244823 0.002404694559042109 -0.002856269270114313 -0.002104212683891874"/>
            <joint name="fr3_joint3" class="big" range="-2.9007 2.9007" frictionloss="1.137"/>
            <geom type="capsule" size="0.055" fromto="0 0 -0.12 0 0 0"/>
            <body name="fr3_link4" pos="0.0825 0 0" euler="1.5707963267948966 0 0">
              <inertial pos="-0.0459100965 0.0630492960 -0.0085187868" mass="2.6155955791"
                        fullinertia="0.03452998321913202 0.028881621933049058 0.04125471171146641 0.01322552265982813 0.01015142998484113 -0.0009762833870704552"/>
              <joint name="fr3_joint4" class="big" range="-3.0421 -0.1518" frictionloss="1.137"/>
              <geom type="capsule" size="0.055" fromto="0 0 0 -0.0825 0.1 0"/>
              <body name="fr3_link5" pos="-0.0825 0.384 0" euler="-1.5707963267948966 0 0">
                <inertial pos="-0.0016039605 0.0292536262 -0.0972965990" mass="2.3271207594"
                          fullinertia="0.051610278463662895 0.04787729713371481 0.016423625579357254 -0.005715173387783472 -0.0035673167625872135 0.010673985108535986"/>
                <joint name="fr3_joint5" class="small" range="-2.8065 2.8065" frictionloss="0.763"/>
                <geom type="capsule" size="0.05" fromto="0 0 -0.25 0 0 0"/>
                <body name="fr3_link6" euler="1.5707963267948966 0 0">
                  <inertial pos="0.0597131221 -0.0410294666 -0.0101692726" mass="1.8170376524"
                            fullinertia="0.005412333594383447 0.014058329545509979 0.016080817924212554 0.006193456360285834 0.0014219289306117652 -0.0013140753741120031"/>
                  <joint name="fr3_joint6" class="small" range="0.5445 4.5169" frictionloss="0.44"/>
                  <geom type="capsule" size="0.045" fromto="0 0 0 0.088 0 0"/>
                  <body name="fr3_link7" pos="0.088 0 0" euler="1.5707963267948966 0 0">
                    <inertial pos="0.0045225817 0.0086261921 -0.0161633251" mass="0.6271432862"
                              fullinertia="0.00021092389150104718 0.00017718568002411474 5.993190599659971e-05 -2.433299114461931e-05 4.564480393778983e-05 8.744070223226438e-05"/>
                    <joint name="fr3_joint7" class="small" range="-3.0159 3.0159" frictionloss="0.248"/>
                    <geom type="cylinder" size="0.04 0.03" pos="0 0 0.077"/>
                    <site name="ee" pos="0 0 0.107" size="0.01"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="fr3_motor1" joint="fr3_joint1" ctrlrange="-87 87"/>
    <motor name="fr3_motor2" joint="fr3_joint2" ctrlrange="-87 87"/>
    <motor name="fr3_motor3" joint="fr3_joint3" ctrlrange="-87 87"/>
    <motor name="fr3_motor4" joint="fr3_joint4" ctrlrange="-87 87"/>
    <motor name="fr3_motor5" joint="fr3_joint5" ctrlrange="-12 12"/>
    <motor name="fr3_motor6" joint="fr3_joint6" ctrlrange="-12 12"/>
    <motor name="fr3_motor7" joint="fr3_joint7" ctrlrange="-12 12"/>
  </actuator>
</mujoco>
