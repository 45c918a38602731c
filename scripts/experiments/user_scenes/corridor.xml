<?xml version="1.0" encoding="utf-8"?>
<scene version="3.0.0">
    <default name="width" value="160"/>
    <default name="height" value="100"/>
    <default name="spp" value="64"/>
    <integrator type="direct"/>
    <sensor type="perspective">
        <float name="fov" value="35"/>
        <transform name="to_world"><lookat origin="-1.2, 0.4, 0" target="0.3, 0.1, 6" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm"><integer name="width" value="$width"/><integer name="height" value="$height"/>
            <rfilter type="box"/></film>
    </sensor>
    <emitter type="point"><point name="position" x="2" y="3" z="2"/><rgb name="intensity" value="40"/></emitter>
    <emitter type="constant"><rgb name="radiance" value="0.05"/></emitter>
    <shape type="cube"><transform name="to_world"><scale x="0.3" y="0.6" z="0.3"/><translate x="0.5" y="-0.4" z="3"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.8, 0.3, 0.3"/></bsdf></shape>
    <shape type="cube"><transform name="to_world"><scale x="0.3" y="0.6" z="0.3"/><translate x="0.5" y="-0.4" z="5"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.3, 0.8, 0.3"/></bsdf></shape>
    <shape type="cube"><transform name="to_world"><scale x="0.3" y="0.6" z="0.3"/><translate x="0.5" y="-0.4" z="7"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.3, 0.3, 0.8"/></bsdf></shape>
    <shape type="cube"><transform name="to_world"><scale x="0.3" y="0.6" z="0.3"/><translate x="0.5" y="-0.4" z="9"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.8, 0.8, 0.3"/></bsdf></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="20"/><rotate x="1" angle="-90"/><translate y="-1" z="10"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.6"/></bsdf></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="20"/><rotate y="1" angle="-90"/><translate x="2.5" z="10"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.5"/></bsdf></shape>
</scene>
