<scene version="3.0.0">
    <!-- A known failure (see docs/stability.md, "Known failures"): a path-traced floor with a
         checkerboard, a cube, a rough-conductor sphere, an area light and a constant sky, 160x120.
         Target: Mitsuba's thinlens at focus_dist 5, defocus_angle 2 (1024 spp, seed 7). -->
    <default name="spp" value="64"/>
    <default name="width" value="160"/>
    <default name="height" value="120"/>
    <integrator type="path"><integer name="max_depth" value="4"/></integrator>
    <sensor type="thinlens">
        <float name="fov" value="40"/>
        <float name="focus_distance" value="5"/>
        <float name="aperture_radius" value="0.05"/>
        <transform name="to_world"><lookat origin="0, 1, 6" target="0, 0.6, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm"><integer name="width" value="$width"/><integer name="height" value="$height"/>
            <rfilter type="box"/></film>
    </sensor>
    <emitter type="constant"><rgb name="radiance" value="0.3"/></emitter>
    <shape type="rectangle">
        <transform name="to_world"><scale value="6"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="diffuse"><texture name="reflectance" type="checkerboard"><transform name="to_uv"><scale x="24" y="24"/></transform></texture></bsdf>
    </shape>
    <shape type="cube">
        <transform name="to_world"><scale value="0.5"/><translate x="-1" y="0.5" z="1.5"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.8, 0.2, 0.2"/></bsdf>
    </shape>
    <shape type="sphere">
        <point name="center" x="1" y="0.6" z="-1.5"/><float name="radius" value="0.6"/>
        <bsdf type="roughconductor"/>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale x="1.5" y="1"/><translate x="0" y="2.5" z="-4"/></transform>
        <emitter type="area"><rgb name="radiance" value="4"/></emitter>
    </shape>
</scene>
