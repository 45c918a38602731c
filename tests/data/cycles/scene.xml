<!-- Written by make_target.py: the Cycles target's scene for Mitsuba (emission only). -->
<scene version="3.0.0">
    <default name="spp" value="64"/>
    <default name="width" value="96"/>
    <default name="height" value="72"/>
    <integrator type="path"><integer name="max_depth" value="1"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="39.59775271"/>
        <string name="fov_axis" value="x"/>
        <float name="near_clip" value="0.05"/>
        <float name="far_clip" value="1000"/>
        <transform name="to_world">
            <matrix value="-1 0 0 0 0 0.1736481777 0.984807753 -5 0 0.984807753 -0.1736481777 1.3 0 0 0 1"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$width"/>
            <integer name="height" value="$height"/>
            <string name="pixel_format" value="rgb"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <emitter type="constant"><rgb name="radiance" value="0.3, 0.45, 0.7"/></emitter>
    <shape type="ply" id="spheres_near">
        <string name="filename" value="spheres_near.ply"/>
        <boolean name="face_normals" value="true"/>
        <bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf>
        <emitter type="area"><rgb name="radiance" value="0.9, 0.2, 0.1"/></emitter>
    </shape>
    <shape type="ply" id="spheres_mid">
        <string name="filename" value="spheres_mid.ply"/>
        <boolean name="face_normals" value="true"/>
        <bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf>
        <emitter type="area"><rgb name="radiance" value="0.1, 0.8, 0.2"/></emitter>
    </shape>
    <shape type="ply" id="spheres_far">
        <string name="filename" value="spheres_far.ply"/>
        <boolean name="face_normals" value="true"/>
        <bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf>
        <emitter type="area"><rgb name="radiance" value="0.2, 0.3, 0.9"/></emitter>
    </shape>
    <shape type="ply" id="ground_light">
        <string name="filename" value="ground_light.ply"/>
        <boolean name="face_normals" value="true"/>
        <bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf>
        <emitter type="area"><rgb name="radiance" value="0.8, 0.78, 0.7"/></emitter>
    </shape>
    <shape type="ply" id="ground_dark">
        <string name="filename" value="ground_dark.ply"/>
        <boolean name="face_normals" value="true"/>
        <bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf>
        <emitter type="area"><rgb name="radiance" value="0.12, 0.1, 0.08"/></emitter>
    </shape>
</scene>
