<?xml version="1.0" encoding="utf-8"?>
<scene version="3.0.0">
    <default name="width" value="128"/>
    <default name="height" value="96"/>
    <default name="spp" value="64"/>
    <integrator type="path"><integer name="max_depth" value="8"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="45"/>
        <transform name="to_world">
            <lookat origin="0, 1.2, -0.5" target="0, 0.7, 5" up="0, 1, 0"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$width"/>
            <integer name="height" value="$height"/>
        </film>
    </sensor>
    <emitter type="constant"><rgb name="radiance" value="0.3"/></emitter>
    <emitter type="directional">
        <vector name="direction" x="0.3" y="-1" z="-0.5"/>
        <rgb name="irradiance" value="2.5"/>
    </emitter>
    <shape type="rectangle">
        <transform name="to_world"><scale x="0.5" y="0.3"/><rotate y="1" angle="180"/><translate x="1.3" y="2.0" z="6.5"/></transform>
        <emitter type="area"><rgb name="radiance" value="12"/></emitter>
    </shape>
    <shape type="sphere">
        <point name="center" x="-0.3" y="0.6" z="3.6"/>
        <float name="radius" value="0.6"/>
        <bsdf type="dielectric"><float name="int_ior" value="1.5"/></bsdf>
    </shape>
    <shape type="disk">
        <transform name="to_world"><scale value="0.5"/><rotate x="1" angle="-90"/><translate x="0.9" y="0.01" z="4.5"/></transform>
        <bsdf type="diffuse"><texture type="bitmap" name="reflectance">
            <string name="filename" value="../../../examples/textures/noise_b.png"/></texture></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="10"/><rotate x="1" angle="-90"/><translate z="6"/></transform>
        <bsdf type="roughplastic"><rgb name="diffuse_reflectance" value="0.35"/><float name="alpha" value="0.2"/></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="10"/><rotate y="1" angle="180"/><translate z="7"/></transform>
        <bsdf type="diffuse"><texture type="bitmap" name="reflectance">
            <string name="filename" value="../../../examples/textures/noise_a.png"/>
            <transform name="to_uv"><scale value="4"/></transform></texture></bsdf>
    </shape>
</scene>
