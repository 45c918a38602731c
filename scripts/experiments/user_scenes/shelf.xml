<?xml version="1.0" encoding="utf-8"?>
<scene version="3.0.0">
    <default name="width" value="160"/>
    <default name="height" value="120"/>
    <default name="spp" value="64"/>
    <integrator type="path"><integer name="max_depth" value="5"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="50"/>
        <transform name="to_world">
            <lookat origin="0.3, 1.6, -0.5" target="0, 0.2, 5" up="0, 1, 0"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$width"/>
            <integer name="height" value="$height"/>
        </film>
    </sensor>
    <emitter type="constant"><rgb name="radiance" value="0.15"/></emitter>
    <emitter type="spot">
        <transform name="to_world"><lookat origin="-2, 5, 2" target="0, 0, 5.5"/></transform>
        <rgb name="intensity" value="60"/>
        <float name="cutoff_angle" value="35"/>
    </emitter>
    <shape type="sphere">
        <point name="center" x="-0.8" y="0.5" z="3.5"/>
        <float name="radius" value="0.5"/>
        <bsdf type="roughconductor"><string name="material" value="Au"/><float name="alpha" value="0.15"/></bsdf>
    </shape>
    <shape type="cylinder">
        <point name="p0" x="0.9" y="0" z="5.5"/>
        <point name="p1" x="0.9" y="1.4" z="5.5"/>
        <float name="radius" value="0.35"/>
        <bsdf type="diffuse"><texture type="bitmap" name="reflectance">
            <string name="filename" value="../../../examples/textures/noise_a.png"/></texture></bsdf>
    </shape>
    <shape type="cube">
        <transform name="to_world"><scale value="0.4"/><rotate y="1" angle="30"/><translate x="-0.2" y="0.4" z="8"/></transform>
        <bsdf type="plastic"><rgb name="diffuse_reflectance" value="0.2, 0.4, 0.7"/></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="12"/><rotate x="1" angle="-90"/><translate z="8"/></transform>
        <bsdf type="diffuse"><texture type="checkerboard" name="reflectance">
            <rgb name="color0" value="0.2"/><rgb name="color1" value="0.7"/>
            <transform name="to_uv"><scale value="12"/></transform></texture></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="12"/><translate z="12"/></transform>
        <bsdf type="diffuse"><texture type="bitmap" name="reflectance">
            <string name="filename" value="../../../examples/textures/noise_c.png"/>
            <transform name="to_uv"><scale value="3"/></transform></texture></bsdf>
    </shape>
</scene>
