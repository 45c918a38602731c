<?xml version="1.0" encoding="utf-8"?>
<scene version="3.0.0">
    <default name="width" value="160"/>
    <default name="height" value="120"/>
    <default name="spp" value="64"/>
    <integrator type="volpath"><integer name="max_depth" value="4"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="45"/>
        <transform name="to_world"><lookat origin="0, 0.8, -1" target="0, 0.1, 4" up="0, 1, 0"/></transform>
        <sampler type="multijitter"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm"><integer name="width" value="$width"/><integer name="height" value="$height"/>
            <rfilter type="tent"/></film>
    </sensor>
    <emitter type="envmap"><string name="filename" value="sky.exr"/></emitter>
    <shape type="shapegroup" id="knotg">
        <shape type="ply"><string name="filename" value="knot.ply"/>
            <bsdf type="roughplastic"><rgb name="diffuse_reflectance" value="0.7, 0.3, 0.2"/></bsdf></shape>
    </shape>
    <shape type="instance"><ref id="knotg"/><transform name="to_world"><translate x="-0.6" y="0.1" z="2.2"/></transform></shape>
    <shape type="instance"><ref id="knotg"/><transform name="to_world"><rotate y="1" angle="40"/><translate x="0.5" y="0.2" z="4"/></transform></shape>
    <shape type="instance"><ref id="knotg"/><transform name="to_world"><rotate x="1" angle="60"/><translate x="1.6" y="0.4" z="7"/></transform></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="15"/><rotate x="1" angle="-90"/><translate y="-0.5" z="8"/></transform>
        <bsdf type="diffuse"><texture type="bitmap" name="reflectance">
            <string name="filename" value="../../../examples/textures/noise_a.png"/>
            <transform name="to_uv"><scale value="6"/></transform></texture></bsdf></shape>
</scene>
