<!-- ARIO robot model. The single source is ariojax/data/ario.xml (shipped with the package, see
     the comments there and ariojax/robot.py); this file includes it, so loading this path gives the
     same model. MuJoCo resolves include paths relative to the top-level model file's directory. -->
<mujoco model="ario">
  <include file="../ariojax/data/ario.xml"/>
</mujoco>
